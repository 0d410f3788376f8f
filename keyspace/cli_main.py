"""``icoil``: one command, subcommands found by entry points (group ``icoil.commands``).

Each package registers its own subcommands in pyproject.toml, as python-can finds its bus
backends by name, so no package imports another to be reachable from the command line.
A subcommand is a ``main(argv) -> int`` whose docstring's first line is its help text.
"""

from __future__ import annotations

import sys
from importlib.metadata import entry_points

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


def main(argv: list[str] | None = None) -> int:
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


if __name__ == "__main__":
    sys.exit(main())
