"""CAN buses through python-can, opened by name from a frozen config.

``CanPort`` is a context manager around one python-can bus: only whitelisted ids with 8 data
bytes are sent; send/receive errors (bus-off, ENOBUFS = errno 105, CanOperationError) are
counted, logged (rate-limited) and reported, never raised into the loop; on exit it sends the
owner's stop frames (the car is left safe), then shuts the bus down. Reading is a plain
``recv`` loop in the owner's thread: python-can's Notifier thread stops silently on the first
exception unless its listener has ``on_error`` (DESIGN.md section 6), so we avoid it.
"""

from __future__ import annotations

import errno
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import can

from .codec import FRAME_LENGTH_BYTES, CanFrame
from .errors import BusOpenError

log = logging.getLogger(__name__)

SUPPORTED_INTERFACES = ("socketcan", "slcan", "virtual")
CAN_ERR_BUSOFF = 0x40  # error-frame class bit (linux/can/error.h)


@dataclass(frozen=True, kw_only=True)
class BusConfig:
    """Which bus to open: interface name, channel (vcan0, can0, /dev/ttyACM0, any name for
    virtual), bitrate in bit/s (slcan only; socketcan takes it from ``ip link``)."""

    interface: str = "virtual"
    channel: str = "vcan0"
    bitrate_bps: int = 500_000
    receive_own_messages: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)


def open_bus(config: BusConfig) -> can.BusABC:
    """Open a python-can bus from ``config``; raises BusOpenError."""
    if config.interface not in SUPPORTED_INTERFACES:
        raise BusOpenError(f"interface {config.interface!r} not in {SUPPORTED_INTERFACES}")
    kwargs: dict[str, Any] = {"interface": config.interface, "channel": config.channel,
                              "receive_own_messages": config.receive_own_messages}
    if config.interface == "slcan":
        kwargs["bitrate"] = config.bitrate_bps
    kwargs.update(config.options)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusOpenError(f"cannot open {config.interface}:{config.channel}: {exc}") from exc


@dataclass
class BusCounters:
    """Transport diagnostics (monotonic counts)."""

    tx_frames: int = 0
    tx_rejected: int = 0
    tx_errors: int = 0
    tx_enobufs: int = 0
    bus_off: int = 0
    rx_frames: int = 0
    rx_error_frames: int = 0
    rx_errors: int = 0


class CanPort:
    """A bus with a TX whitelist, counted errors, and a safe exit."""

    def __init__(self, config: BusConfig, *, tx_ids: Iterable[int],
                 safe_frames: Callable[[], list[CanFrame]] | None = None,
                 bus: can.BusABC | None = None, log_every_s: float = 1.0) -> None:
        self.config = config
        self.counters = BusCounters()
        self._tx_ids = frozenset(tx_ids)
        self._safe_frames = safe_frames
        self._bus = bus if bus is not None else open_bus(config)
        self._log_every_ns = int(log_every_s * 1e9)
        self._last_log_ns = 0
        self.last_error = ""

    def __enter__(self) -> "CanPort":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return not getattr(self._bus, "_is_shutdown", False)

    def close(self) -> None:
        """Send the safe (stop/disable) frames, then shut the bus down. Idempotent."""
        if not self.is_open:
            return
        try:
            if self._safe_frames is not None:
                for frame in self._safe_frames():
                    self.send(frame)
        finally:
            self._bus.shutdown()

    def send(self, frame: CanFrame) -> bool:
        """Send one frame; False (counted, logged) if rejected or the transport failed."""
        if frame.arbitration_id not in self._tx_ids or len(frame.data) != FRAME_LENGTH_BYTES:
            self.counters.tx_rejected += 1
            self._report(f"TX rejected: id 0x{frame.arbitration_id:x} len {len(frame.data)}")
            return False
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                          is_extended_id=False)
        try:
            self._bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as exc:
            code = getattr(exc, "errno", None) or getattr(exc, "error_code", None)
            if code == errno.ENOBUFS:
                self.counters.tx_enobufs += 1
            elif code == errno.ENETDOWN or "bus-off" in str(exc).lower():
                self.counters.bus_off += 1
            else:
                self.counters.tx_errors += 1
            self._report(f"TX failed: {exc!r}")
            return False
        self.counters.tx_frames += 1
        return True

    def recv(self, timeout_s: float) -> can.Message | None:
        """One data frame or None (timeout, error frame, or a counted receive error)."""
        try:
            msg = self._bus.recv(timeout=max(0.0, timeout_s))
        except (can.CanError, OSError) as exc:
            self.counters.rx_errors += 1
            self._report(f"RX failed: {exc!r}")
            time.sleep(min(timeout_s, 0.01))
            return None
        if msg is None:
            return None
        if msg.is_error_frame:
            self.counters.rx_error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.counters.bus_off += 1
                self._report("bus-off reported by error frame")
            return None
        self.counters.rx_frames += 1
        return msg

    def _report(self, text: str) -> None:
        self.last_error = text
        now = time.monotonic_ns()
        if now - self._last_log_ns >= self._log_every_ns:
            self._last_log_ns = now
            log.warning("%s:%s %s (counters %s)", self.config.interface, self.config.channel,
                        text, self.counters)
