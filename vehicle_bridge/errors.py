"""Exception root of vehicle_bridge and its children, named by intent.

Only set-up and programming errors raise. In the control loop bad input becomes a counted,
logged value (``valid=False``, a stop), never an exception.
"""

from __future__ import annotations


class VehicleBridgeError(Exception):
    """Root of every error raised by vehicle_bridge."""


class ConfigError(VehicleBridgeError, ValueError):
    """A configuration value is out of its allowed range or inconsistent."""


class DbcError(VehicleBridgeError, ValueError):
    """The DBC file is missing, malformed, or lacks a message/signal the protocol needs."""


class EncodeError(VehicleBridgeError, ValueError):
    """A frame cannot be encoded (unknown message, non-finite value)."""


class BusError(VehicleBridgeError, OSError):
    """A CAN bus operation failed at the transport (bus-off, ENOBUFS, closed)."""


class BusOpenError(BusError, ConnectionError):
    """A CAN bus could not be opened (unknown interface, missing device)."""
