"""The twin's exception root and its children, named by intent.

Catch :class:`TwinError` to catch everything the twin raises on purpose. Each child also
inherits the matching built-in, so ``except ValueError`` still works for bad input.
"""

from __future__ import annotations

__all__ = [
    "TwinError",
    "InvalidCommandError",
    "ConfigError",
    "ScenarioError",
    "SimStateError",
    "RenderError",
]


class TwinError(Exception):
    """Root of every error the twin raises on purpose."""


class InvalidCommandError(TwinError, ValueError):
    """A drive command is malformed (NaN/inf, out of range, wrong type). The sim ignores it."""


class ConfigError(TwinError, ValueError):
    """A configuration value or key is invalid."""


class ScenarioError(TwinError, ValueError):
    """A scenario cannot be made (unknown level or start, impossible obstacle count)."""


class SimStateError(TwinError, RuntimeError):
    """The sim is used out of order (step before reset, use after close)."""


class RenderError(TwinError, RuntimeError):
    """A camera could not be rendered (EGL asked for but not available, renderer failure)."""
