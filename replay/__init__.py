"""MCAP record, play, inspect and the building blocks of re-simulation (DESIGN.md §7).

Recordings are ordinary ROS 2 MCAP files (profile ``ros2``, ``ros2msg`` schemas, ``cdr``
messages); see docs/replay.md.
"""

from .diff import Divergence, Frame, diff_commands, diff_messages, frames
from .errors import (CorruptRecordingError, NotRos2RecordingError, RecorderError,
                     RecordingNotFoundError, ReplayError)
from .reader import DecodedMessage, RecordedMessage, Recording, open_recording

__all__ = ["CorruptRecordingError", "DecodedMessage", "Divergence", "Frame", "NotRos2RecordingError",
           "RecordedMessage", "RecorderError", "Recording", "RecordingNotFoundError", "ReplayError",
           "diff_commands", "diff_messages", "frames", "open_recording"]
