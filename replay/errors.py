"""Replay's exceptions: one root, children named by intent."""

from __future__ import annotations


class ReplayError(Exception):
    """Root of every error raised by :mod:`replay`."""


class RecordingNotFoundError(ReplayError, FileNotFoundError):
    """The recording file does not exist."""


class CorruptRecordingError(ReplayError, ValueError):
    """A file that is not MCAP at all, or not readable even up to its first chunk."""


class NotRos2RecordingError(ReplayError, ValueError):
    """An MCAP file whose channels are not ROS 2 CDR (another profile or encoding)."""


class RecorderError(ReplayError, RuntimeError):
    """The recorder could not start or was used after close."""
