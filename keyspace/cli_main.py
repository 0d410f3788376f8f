"""``icoil``: the console entry point (``python -m keyspace.cli_main``); the dispatcher is
:func:`keyspace.cli.icoil_main`."""

from __future__ import annotations

import sys

from keyspace.cli import icoil_main as main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
