"""Zenoh session configuration and the embedded router, as rmw_zenoh does it.

Embedded default (no file, no environment): a router listens on ``tcp/127.0.0.1:7447``
(``icoil router``, or started by launchers such as ``icoil demo`` when none answers), and
every node is a *peer* that connects to it and listens on ``tcp/127.0.0.1:0`` so peers talk
to each other directly; multicast scouting off, gossip on, timestamping on.

Other set-ups (another router, client mode, several hosts, TLS, access control) come from a
JSON5 Zenoh config file: ``--zenoh-config FILE`` or ``ZENOH_SESSION_CONFIG_URI`` (the name
rmw_zenoh uses), and single values from ``ZENOH_CONFIG_OVERRIDE='path=json5;path=json5'``
(rmw_zenoh's syntax). ``ROS_DOMAIN_ID`` picks the domain (default 0).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import zenoh

from .errors import ConfigError, SessionError

log = logging.getLogger(__name__)

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
PEER_LISTEN_ENDPOINT = "tcp/127.0.0.1:0"
ENV_SESSION_CONFIG = "ZENOH_SESSION_CONFIG_URI"
ENV_ROUTER_CONFIG = "ZENOH_ROUTER_CONFIG_URI"
ENV_OVERRIDE = "ZENOH_CONFIG_OVERRIDE"
ENV_DOMAIN = "ROS_DOMAIN_ID"

_live_lock = threading.Lock()
_live_sessions: dict[int, str] = {}


@dataclass(frozen=True, kw_only=True)
class SessionConfig:
    """How one process joins the key space.

    ``connect`` / ``listen`` are Zenoh endpoints (``tcp/127.0.0.1:7447``); ``overrides`` are
    ``(json path, json5 value)`` pairs applied last; ``config_file``, when set, replaces the
    embedded defaults (the file decides mode and endpoints unless overridden).
    """

    mode: str = "peer"
    connect: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    listen: tuple[str, ...] = (PEER_LISTEN_ENDPOINT,)
    config_file: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()
    domain_id: int = 0
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"zenoh mode must be peer, client or router, not {self.mode!r}")
        if not 0 <= self.domain_id <= 232:
            raise ConfigError(f"ROS domain id must be in 0..232, got {self.domain_id}")

    def override(self, **changes) -> "SessionConfig":
        return replace(self, **changes)

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, **explicit) -> "SessionConfig":
        """Defaults, then the environment, then ``explicit`` keyword values."""
        env = os.environ if environ is None else environ
        kw: dict = {}
        if env.get(ENV_SESSION_CONFIG):
            kw["config_file"] = env[ENV_SESSION_CONFIG]
        if env.get(ENV_OVERRIDE):
            kw["overrides"] = parse_overrides(env[ENV_OVERRIDE])
        if env.get(ENV_DOMAIN):
            try:
                kw["domain_id"] = int(env[ENV_DOMAIN])
            except ValueError:
                raise ConfigError(f"{ENV_DOMAIN}={env[ENV_DOMAIN]!r} is not an integer") from None
        kw.update({k: v for k, v in explicit.items() if v is not None})
        return cls(**kw)

    @classmethod
    def router(cls, listen: Sequence[str] = (DEFAULT_ROUTER_ENDPOINT,), **kw) -> "SessionConfig":
        return cls(mode="router", connect=(), listen=tuple(listen), **kw)

    def router_endpoint(self) -> str | None:
        """The first tcp endpoint this config connects to (where a router should answer)."""
        for ep in self.connect:
            if ep.startswith("tcp/"):
                return ep
        return None

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config this describes (file first, embedded defaults otherwise)."""
        if self.config_file:
            path = Path(self.config_file.removeprefix("file://"))
            if not path.is_file():
                raise ConfigError(f"zenoh config file {path} does not exist")
            try:
                conf = zenoh.Config.from_file(str(path))
            except Exception as exc:
                raise ConfigError(f"zenoh config file {path} is not valid: {exc}") from exc
        else:
            conf = zenoh.Config()
            _insert(conf, "mode", self.mode)
            if self.mode != "router":
                _insert(conf, "connect/endpoints", list(self.connect))
            _insert(conf, "listen/endpoints", list(self.listen if self.mode != "client" else ()))
            _insert(conf, "scouting/multicast/enabled", False)
            _insert(conf, "scouting/gossip/enabled", True)
            _insert(conf, "timestamping/enabled", {"router": True, "peer": True, "client": True})
            _insert(conf, "connect/timeout_ms", int(self.connect_timeout_s * 1000))
        for path_, value in self.overrides:
            try:
                conf.insert_json5(path_, value)
            except Exception as exc:
                raise ConfigError(f"bad zenoh override {path_}={value}: {exc}") from exc
        return conf


def parse_overrides(text: str) -> tuple[tuple[str, str], ...]:
    """``'connect/endpoints=["tcp/127.0.0.1:7447"];mode="client"'`` -> pairs."""
    pairs = []
    for item in filter(None, (p.strip() for p in text.split(";"))):
        if "=" not in item:
            raise ConfigError(f"{ENV_OVERRIDE} entry {item!r} is not path=value")
        key, value = item.split("=", 1)
        pairs.append((key.strip(), value.strip()))
    return tuple(pairs)


def _insert(conf: zenoh.Config, path: str, value) -> None:
    conf.insert_json5(path, json.dumps(value))


def open_session(config: SessionConfig | None = None) -> zenoh.Session:
    """Open a Zenoh session; raise :class:`SessionError` with the reason on failure."""
    cfg = config or SessionConfig.from_env()
    try:
        session = zenoh.open(cfg.to_zenoh())
    except ConfigError:
        raise
    except Exception as exc:
        raise SessionError(f"could not open a zenoh {cfg.mode} session: {exc}") from exc
    with _live_lock:
        _live_sessions[id(session)] = str(session.info.zid())
    log.debug("opened zenoh %s session %s", cfg.mode, session.info.zid())
    return session


def close_session(session: zenoh.Session) -> None:
    with _live_lock:
        _live_sessions.pop(id(session), None)
    if not session.is_closed():
        session.close()


def live_sessions() -> list[str]:
    """Zids of sessions opened through :func:`open_session` and not yet closed."""
    with _live_lock:
        return list(_live_sessions.values())


def endpoint_host_port(endpoint: str) -> tuple[str, int]:
    """``tcp/127.0.0.1:7447`` -> ("127.0.0.1", 7447)."""
    try:
        proto, addr = endpoint.split("/", 1)
        host, port = addr.split("#", 1)[0].rsplit(":", 1)
        return host.strip("[]"), int(port)
    except ValueError:
        raise ConfigError(f"endpoint {endpoint!r} is not of the form proto/host:port") from None


def router_answers(endpoint: str = DEFAULT_ROUTER_ENDPOINT, timeout_s: float = 0.5) -> bool:
    """True when something accepts TCP connections at ``endpoint``."""
    host, port = endpoint_host_port(endpoint)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


@dataclass
class EmbeddedRouter:
    """A Zenoh router running in this process (a session in router mode)."""

    listen: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    extra: SessionConfig | None = None
    session: zenoh.Session | None = field(default=None, init=False)

    def start(self) -> "EmbeddedRouter":
        cfg = self.extra or SessionConfig.router(self.listen)
        self.session = open_session(cfg)
        for ep in self.listen:
            if ep.startswith("tcp/") and not _wait_until(lambda: router_answers(ep), 5.0):
                self.stop()
                raise SessionError(f"router did not come up on {ep}")
        log.info("zenoh router %s listening on %s", self.session.info.zid(), ", ".join(self.listen))
        return self

    def stop(self) -> None:
        if self.session is not None:
            close_session(self.session)
            self.session = None

    def __enter__(self) -> "EmbeddedRouter":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


@contextlib.contextmanager
def ensure_router(config: SessionConfig | None = None) -> Iterator[EmbeddedRouter | None]:
    """Yield with a router answering where ``config`` connects, starting one if none does.

    Only the embedded default (a peer connecting to a loopback tcp endpoint, no config file)
    starts a router; otherwise the user's set-up is left as it is.
    """
    cfg = config or SessionConfig.from_env()
    endpoint = cfg.router_endpoint()
    if cfg.config_file or cfg.mode == "router" or endpoint is None or router_answers(endpoint):
        yield None
        return
    host, _ = endpoint_host_port(endpoint)
    if host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("no router answers at %s; not starting one for a remote endpoint", endpoint)
        yield None
        return
    router = EmbeddedRouter(listen=(endpoint,))
    with router:
        yield router


def _wait_until(predicate, timeout_s: float, period_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()
