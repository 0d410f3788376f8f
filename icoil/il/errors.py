"""Exceptions of the imitation-learning package: one root, children named by intent.

Every error raised on purpose by :mod:`icoil.il` derives from :class:`ILError`; each child also
inherits the matching built-in so callers that only know Python's exceptions still catch it
(a missing model is also a ``FileNotFoundError``, an incompatible one a ``ValueError``).
"""

from __future__ import annotations

__all__ = [
    "ILError",
    "ModelNotFoundError",
    "IncompatibleModelError",
    "InvalidActionError",
    "DatasetError",
    "DatasetNotFoundError",
    "InvalidInputError",
]


class ILError(Exception):
    """Root of every error raised by :mod:`icoil.il`."""


class ModelNotFoundError(ILError, FileNotFoundError):
    """The checkpoint file does not exist (no model was trained or shipped at that path)."""


class IncompatibleModelError(ILError, ValueError):
    """The file exists but is not an IL checkpoint this code can load (format, version, shapes)."""


class InvalidActionError(ILError, ValueError):
    """An action command or class index outside the action table (NaN, out of range)."""


class DatasetError(ILError, ValueError):
    """A dataset directory, shard or card is malformed or inconsistent."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """The dataset directory or its card does not exist."""


class InvalidInputError(ILError, ValueError):
    """A BEV image that does not match the model's input spec (shape, dtype)."""
