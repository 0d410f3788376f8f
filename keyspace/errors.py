"""The key space's exceptions: one root, children named by intent."""

from __future__ import annotations


class KeyspaceError(Exception):
    """Root of every error raised by :mod:`keyspace`."""


class UnknownTypeError(KeyspaceError, KeyError):
    """A message type name that the type store does not know."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message readable
        return str(self.args[0]) if self.args else "unknown message type"


class MalformedPayloadError(KeyspaceError, ValueError):
    """A payload that does not deserialize as the expected message type."""


class AttachmentError(KeyspaceError, ValueError):
    """A publication attachment that is not the 33-byte rmw_zenoh form."""


class KeyFormatError(KeyspaceError, ValueError):
    """A key expression or liveliness token that is not in rmw_zenoh form."""


class InvalidNameError(KeyspaceError, ValueError):
    """A node, namespace or topic name that is not a valid ROS 2 name."""


class ConfigError(KeyspaceError, ValueError):
    """A Zenoh session configuration that cannot be used."""


class SessionError(KeyspaceError, ConnectionError):
    """A Zenoh session that could not be opened or was used after close."""
