"""Exceptions raised on purpose by :mod:`icoil.co`.

Catch :class:`COError` to catch all of them. Each child also inherits the matching built-in,
so ``except ValueError`` keeps working for callers that do not know this package.
"""

from __future__ import annotations


class COError(Exception):
    """Root of every error the CO package raises on purpose."""


class InvalidBoxError(COError, ValueError):
    """An obstacle box with a NaN/inf field or a non-positive size."""


class InvalidPoseError(COError, ValueError):
    """A pose or ego state with a NaN/inf field."""


class ConfigError(COError, ValueError):
    """An inconsistent configuration value."""


class PlanningError(COError, RuntimeError):
    """The reference planner found no collision-free path."""


class SolveTimeoutError(COError, TimeoutError):
    """A solver call ran past its wall-clock bound and was abandoned."""
