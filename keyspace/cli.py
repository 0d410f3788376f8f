"""Shared command-line helpers (Zenoh options, logging), the ``icoil`` dispatcher (subcommands
found by entry points, group ``icoil.commands``: each package registers its own in
pyproject.toml, as python-can finds its bus backends by name, so no package imports another to
be reachable from the command line; a subcommand is a ``main(argv) -> int`` whose docstring's
first line is its help text) and the key space's own commands: ``icoil router`` and ``icoil topics``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from importlib.metadata import entry_points

from .session import DEFAULT_ROUTER_ENDPOINT, EmbeddedRouter, SessionConfig, open_session, close_session


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """The Zenoh options every node command takes."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="JSON5 Zenoh config (default: $ZENOH_SESSION_CONFIG_URI, else the embedded "
                        f"default: a peer connecting to {DEFAULT_ROUTER_ENDPOINT})")
    g.add_argument("--connect", metavar="ENDPOINT", action="append",
                   help=f"router endpoint to connect to (repeatable; default {DEFAULT_ROUTER_ENDPOINT})")
    g.add_argument("--zenoh-mode", choices=("peer", "client"), help="zenoh session mode (default peer)")
    g.add_argument("--domain", type=int, metavar="ID", help="ROS domain id (default $ROS_DOMAIN_ID or 0)")


def session_config(args: argparse.Namespace) -> SessionConfig:
    """SessionConfig from the environment overridden by the command line."""
    return SessionConfig.from_env(
        config_file=getattr(args, "zenoh_config", None),
        connect=tuple(args.connect) if getattr(args, "connect", None) else None,
        mode=getattr(args, "zenoh_mode", None),
        domain_id=getattr(args, "domain", None),
        listen=() if getattr(args, "zenoh_mode", None) == "client" else None,
    )


def zenoh_argv(args: argparse.Namespace) -> list[str]:
    """The Zenoh options of ``args`` as argv, to hand on to a child process (launchers)."""
    out: list[str] = []
    if getattr(args, "zenoh_config", None):
        out += ["--zenoh-config", args.zenoh_config]
    for ep in getattr(args, "connect", None) or ():
        out += ["--connect", ep]
    if getattr(args, "zenoh_mode", None):
        out += ["--zenoh-mode", args.zenoh_mode]
    if getattr(args, "domain", None) is not None:
        out += ["--domain", str(args.domain)]
    return out


def add_log_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")


def setup_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING if getattr(args, "quiet", False) else (
        logging.DEBUG if getattr(args, "verbose", 0) > 1 else
        logging.INFO if getattr(args, "verbose", 0) == 1 else logging.WARNING)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


class StopFlag:
    """Set by SIGINT/SIGTERM; ``wait(s)`` sleeps until set or timeout."""

    def __init__(self) -> None:
        self._event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._event.set())

    def is_set(self) -> bool:
        return self._event.is_set()

    def set(self) -> None:
        self._event.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._event.wait(timeout_s)


def router_main(argv: list[str] | None = None) -> int:
    """Run a Zenoh router (the embedded default's hub) until interrupted."""
    p = argparse.ArgumentParser(prog="icoil router", description=router_main.__doc__)
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_ROUTER_ENDPOINT})")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="JSON5 router config (default $ZENOH_ROUTER_CONFIG_URI); TLS, ACL and "
                        "multi-host set-ups go here")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    import os
    listen = tuple(args.listen or (DEFAULT_ROUTER_ENDPOINT,))
    cfg_file = args.zenoh_config or os.environ.get("ZENOH_ROUTER_CONFIG_URI")
    extra = SessionConfig.router(listen, config_file=cfg_file) if cfg_file else None
    stop = StopFlag()
    try:
        router = EmbeddedRouter(listen=listen if not cfg_file else (), extra=extra).start()
    except Exception as exc:
        print(f"icoil router: {exc}", file=sys.stderr)
        return 1
    print(f"zenoh router {router.session.info.zid()} listening on {', '.join(listen)}", flush=True)
    try:
        stop.wait(args.duration)
    finally:
        router.stop()
    return 0


def topics_main(argv: list[str] | None = None) -> int:
    """List the nodes and topics on the key space (like `ros2 node list` / `ros2 topic list -t`)."""
    from .graph import GraphView

    p = argparse.ArgumentParser(prog="icoil topics", description=topics_main.__doc__)
    p.add_argument("--wait", type=float, default=1.0, metavar="S", help="seconds to gather tokens")
    add_zenoh_args(p)
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    cfg = session_config(args)
    session = open_session(cfg)
    try:
        graph = GraphView(session, cfg.domain_id)
        time.sleep(args.wait)
        print("nodes:")
        for n in graph.nodes():
            print(f"  {n}")
        print("topics:")
        for topic, types in sorted(graph.topics().items()):
            print(f"  {topic} [{', '.join(sorted(types))}]")
        graph.close()
    finally:
        close_session(session)
    return 0


GROUP = "icoil.commands"


def _commands() -> dict:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def _summary(ep) -> str:
    try:
        fn = ep.load()
    except Exception as exc:  # a broken plugin must not hide the others
        return f"(unavailable: {type(exc).__name__}: {exc})"
    doc = (fn.__doc__ or "").strip().splitlines()
    return doc[0] if doc else ""


def usage(commands: dict) -> str:
    width = max((len(n) for n in commands), default=8)
    lines = ["usage: icoil <command> [options]   (icoil <command> --help for its options)", "",
             "iCOIL autonomous parking: digital twin, controller, CAN bridge and replay on one",
             "ROS 2-compatible Zenoh key space.", "", "commands:"]
    for name in sorted(commands):
        lines.append(f"  {name:<{width}}  {_summary(commands[name])}")
    return "\n".join(lines)


def icoil_main(argv: list[str] | None = None) -> int:
    """The ``icoil`` command: dispatch to the subcommand named by ``argv[0]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage(commands))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in commands:
        print(f"icoil: unknown command {name!r}\n\n{usage(commands)}", file=sys.stderr)
        return 2
    fn = commands[name].load()
    try:
        return int(fn(rest) or 0)
    except KeyboardInterrupt:
        return 130
