"""RX checks on received frames: checksum, rolling counter, per-message timeout.

A message is lagging once no valid frame arrived for max(period * timeout_period_factor,
timeout_min_s). Each message keeps an error score (opendbc style): +1 per bad checksum or
counter jump, -1 (floor 0) per good frame; the message is in error while the score is at or
above ``error_threshold``. Pure core: ``now_ns`` is passed in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Iterable

from .codec import COUNTER_MODULO, CanCodec, DecodedFrame
from .errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RxConfig:
    """RX check parameters (seconds, counts)."""

    timeout_period_factor: float = 10.0
    timeout_min_s: float = 0.1
    error_threshold: int = 3

    def __post_init__(self) -> None:
        if self.timeout_period_factor <= 0 or self.timeout_min_s <= 0 or self.error_threshold < 1:
            raise ConfigError(f"invalid RxConfig {self}")


@dataclass
class RxCounters:
    """Diagnostics of one RX monitor (monotonic counts)."""

    frames: int = 0
    bad_checksum: int = 0
    bad_length: int = 0
    counter_jumps: int = 0
    unknown_id: int = 0
    decode_error: int = 0
    timeouts: int = 0
    ignored: int = 0


@dataclass
class _Track:
    timeout_ns: int
    last_ns: int | None = None
    last_counter: int | None = None
    score: int = 0
    timed_out: bool = False


class RxMonitor:
    """Decodes frames and tracks the health of a set of monitored messages."""

    def __init__(self, codec: CanCodec, monitored: Iterable[str], config: RxConfig | None = None) -> None:
        self.config = config or RxConfig()
        self._codec = codec
        self._tracks: dict[str, _Track] = {}
        for name in monitored:
            timeout_s = max(codec.period_s(name) * self.config.timeout_period_factor,
                            self.config.timeout_min_s)
            self._tracks[name] = _Track(timeout_ns=int(round(timeout_s * 1e9)))
        self.counters = RxCounters()

    def timeout_s(self, name: str) -> float:
        return self._tracks[name].timeout_ns / 1e9

    def last_rx_ns(self, name: str) -> int | None:
        """Receive time (ns) of the last valid frame of ``name``, None if never."""
        return self._tracks[name].last_ns

    def on_frame(self, now_ns: int, arbitration_id: int, data: bytes) -> DecodedFrame:
        """Decode and check one frame. Returns the decoded frame; invalid ones carry a reason."""
        self.counters.frames += 1
        frame = self._codec.decode(arbitration_id, data)
        track = self._tracks.get(frame.name) if frame.name else None
        if not frame.valid:
            if frame.reason == "unknown_id":
                self.counters.unknown_id += 1
            elif frame.reason == "bad_length":
                self.counters.bad_length += 1
            elif frame.reason == "bad_checksum":
                self.counters.bad_checksum += 1
            else:
                self.counters.decode_error += 1
            if track is not None:
                track.score += 1
            return frame
        if track is None:
            self.counters.ignored += 1
            return frame
        if track.last_counter is not None and frame.counter != (track.last_counter + 1) % COUNTER_MODULO:
            self.counters.counter_jumps += 1
            track.score += 1
            log.debug("%s counter jump %d -> %d", frame.name, track.last_counter, frame.counter)
        else:
            track.score = max(0, track.score - 1)
        track.last_counter = frame.counter
        track.last_ns = now_ns
        track.timed_out = False
        return frame

    def problems(self, now_ns: int) -> dict[str, str]:
        """Problem per unhealthy monitored message: 'not_seen', 'timeout' or 'errors'."""
        out: dict[str, str] = {}
        for name, track in self._tracks.items():
            if track.last_ns is None:
                out[name] = "not_seen"
            elif now_ns - track.last_ns > track.timeout_ns:
                if not track.timed_out:
                    track.timed_out = True
                    self.counters.timeouts += 1
                    log.warning("%s timed out (%.3f s)", name, track.timeout_ns / 1e9)
                out[name] = "timeout"
            elif track.score >= self.config.error_threshold:
                out[name] = "errors"
        return out

    def check(self, now_ns: int) -> str:
        """'' when every monitored message is fresh and error-free, else the first problem
        as '<MESSAGE>:not_seen' / '<MESSAGE>:timeout' / '<MESSAGE>:errors'."""
        for name, problem in self.problems(now_ns).items():
            return f"{name}:{problem}"
        return ""
