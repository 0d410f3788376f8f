"""Exceptions raised on purpose by :mod:`icoil.perception`.

Catch :class:`PerceptionError` for all of them; each child also inherits the matching built-in.
"""

from __future__ import annotations


class PerceptionError(Exception):
    """Root of every error the perception package raises on purpose."""


class CalibrationError(PerceptionError, ValueError):
    """A camera calibration that is missing, inconsistent or degenerate."""


class ImageError(PerceptionError, ValueError):
    """An image of the wrong size, type or encoding for its camera."""


class ConfigError(PerceptionError, ValueError):
    """An inconsistent configuration value."""
