"""SafetyGate: the bridge-side gate between controller commands and the DRIVE_CMD frame.

Rules (DESIGN.md section 6; numbers in GateConfig, documented in docs/can.md):
- clamp throttle/brake to [0, max], steer to +-max_steer_rad;
- rate limits per output frame (steer step, throttle rise) and per window (steer change and
  throttle rise relative to the value at the start of each ``window_s`` window), so extra
  ticks cannot beat the per-frame limit;
- a command older than ``cmd_timeout_s`` or lost controller liveliness -> STOPPED;
- NaN/inf in a command -> rejected, counted, STOPPED;
- RX faults (reported by the caller) -> FAULT; an e-stop latches (ESTOP) until reset;
- leaving STOPPED/FAULT/DISABLED needs an explicit enable; ESTOP needs reset then enable.
Not ENABLED means throttle 0, brake ``stop_brake``, steering held, ENABLE bit 0.
Steering is the bicycle front angle in radians, CCW (left) positive. Pure core: ``now_ns`` in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

from .errors import ConfigError

log = logging.getLogger(__name__)


class GateState(IntEnum):
    """Gate state, as carried in CTRL_HEARTBEAT.CTRL_STATE."""

    DISABLED = 0
    ENABLED = 1
    STOPPED = 2
    FAULT = 3
    ESTOP = 4


class StopReason(IntEnum):
    """Why the gate is not ENABLED, as carried in CTRL_HEARTBEAT.STOP_REASON."""

    NONE = 0
    NOT_ENABLED = 1
    DISABLE_REQUESTED = 2
    STALE_COMMAND = 3
    LIVELINESS_LOST = 4
    NON_FINITE = 5
    RX_FAULT = 6
    ESTOP = 7
    CAR_ESTOP = 8
    CAR_DISENGAGED = 9
    MANUAL_MODE = 10
    BUS_ERROR = 11
    SHUTDOWN = 12


@dataclass(frozen=True, kw_only=True)
class GateConfig:
    """Limits of the gate. Fractions are of full pedal; angles in rad; times in s."""

    max_throttle: float = 1.0
    max_brake: float = 1.0
    max_steer_rad: float = 0.5
    max_steer_step_rad: float = 0.08        # per output frame (4 rad/s at 50 Hz)
    max_throttle_step: float = 0.1          # rise per output frame (5 /s at 50 Hz)
    window_s: float = 0.1
    max_steer_window_rad: float = 0.5       # change within one window (5 rad/s * 0.1 s)
    max_throttle_window_rise: float = 0.6   # rise within one window (6 /s * 0.1 s)
    cmd_timeout_s: float = 0.08             # + one tick (20 ms) keeps the stop within 100 ms
    stop_brake: float = 1.0

    def __post_init__(self) -> None:
        values = (self.max_throttle, self.max_brake, self.max_steer_rad, self.max_steer_step_rad,
                  self.max_throttle_step, self.window_s, self.max_steer_window_rad,
                  self.max_throttle_window_rise, self.cmd_timeout_s)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ConfigError(f"GateConfig values must be finite and > 0: {self}")
        if not 0.0 < self.stop_brake <= self.max_brake or self.max_throttle > 1 or self.max_brake > 1:
            raise ConfigError(f"GateConfig pedal limits must lie in (0, 1]: {self}")


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """A command in physical units: pedals 0..1, steer_rad CCW positive."""

    throttle: float
    brake: float
    steer_rad: float
    reverse: bool = False
    hand_brake: bool = False


@dataclass(frozen=True, slots=True)
class DriveOutput:
    """What goes into one DRIVE_CMD frame."""

    throttle: float
    brake: float
    steer_rad: float
    reverse: bool
    hand_brake: bool
    enable: bool
    state: GateState
    reason: StopReason


@dataclass
class GateCounters:
    """Diagnostics of the gate (monotonic counts)."""

    commands: int = 0
    nan_rejected: int = 0
    stale_stops: int = 0
    liveliness_stops: int = 0
    fault_stops: int = 0
    estops: int = 0
    enables: int = 0
    enable_rejected: int = 0
    throttle_clamped: int = 0
    brake_clamped: int = 0
    steer_clamped: int = 0
    steer_rate_limited: int = 0
    throttle_rate_limited: int = 0


def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


class SafetyGate:
    """Pure safety gate; call ``step(now_ns)`` once per output frame."""

    def __init__(self, config: GateConfig | None = None) -> None:
        self.config = config or GateConfig()
        self.counters = GateCounters()
        self.state = GateState.DISABLED
        self.reason = StopReason.NOT_ENABLED
        self._cmd: DriveCommand | None = None
        self._cmd_ns = -1
        self._enable_ns = -1
        self._throttle = 0.0
        self._steer = 0.0
        self._reverse = False
        self._window_start_ns: int | None = None
        self._window_steer = 0.0
        self._window_throttle = 0.0

    # ---- inputs -------------------------------------------------------------------------
    def on_command(self, now_ns: int, cmd: DriveCommand) -> bool:
        """Accept a command; a non-finite one is rejected (counted) and stops the car."""
        self.counters.commands += 1
        if not all(math.isfinite(v) for v in (cmd.throttle, cmd.brake, cmd.steer_rad)):
            self.counters.nan_rejected += 1
            log.warning("non-finite command rejected: %s", cmd)
            self._stop(GateState.STOPPED, StopReason.NON_FINITE)
            return False
        self._cmd, self._cmd_ns = cmd, now_ns
        return True

    def on_enable(self, now_ns: int, enable: bool, *, blocked_by: str = "") -> bool:
        """Explicit enable (True) or disable (False). ``blocked_by`` non-empty (e.g. an RX
        problem) refuses the enable. Returns whether the gate is ENABLED afterwards."""
        if not enable:
            self._stop(GateState.DISABLED, StopReason.DISABLE_REQUESTED)
            return False
        if self.state == GateState.ENABLED:
            return True
        if self.state == GateState.ESTOP or blocked_by:
            self.counters.enable_rejected += 1
            log.warning("enable rejected: %s", "e-stop latched" if self.state == GateState.ESTOP
                        else blocked_by)
            return False
        self.counters.enables += 1
        self.state, self.reason = GateState.ENABLED, StopReason.NONE
        self._enable_ns = now_ns
        self._throttle = 0.0
        self._window_start_ns = None
        log.info("gate enabled")
        return True

    def on_liveliness(self, now_ns: int, alive: bool) -> None:
        """Controller liveliness changed; losing it stops the car."""
        if not alive and self.state == GateState.ENABLED:
            self.counters.liveliness_stops += 1
            self._stop(GateState.STOPPED, StopReason.LIVELINESS_LOST)

    def on_stop(self, now_ns: int, reason: StopReason) -> None:
        """Stop for ``reason`` (e.g. the car disengaged); STOPPED until an explicit enable."""
        if self.state == GateState.ENABLED:
            self._stop(GateState.STOPPED, reason)

    def on_fault(self, now_ns: int, reason: StopReason = StopReason.RX_FAULT) -> None:
        """An RX/car/bus problem: FAULT and stop (no effect while DISABLED or ESTOP)."""
        if self.state in (GateState.ENABLED, GateState.STOPPED):
            self.counters.fault_stops += 1
            self._stop(GateState.FAULT, reason)

    def on_estop(self, now_ns: int, reason: StopReason = StopReason.ESTOP) -> None:
        """Latch the e-stop: the car stops and stays stopped until ``reset_estop`` + enable."""
        if self.state != GateState.ESTOP:
            self.counters.estops += 1
            self._stop(GateState.ESTOP, reason)

    def reset_estop(self, now_ns: int, *, blocked_by: str = "") -> bool:
        """Clear a latched e-stop to STOPPED (not ENABLED). Refused while ``blocked_by``."""
        if self.state != GateState.ESTOP:
            return True
        if blocked_by:
            log.warning("e-stop reset refused: %s", blocked_by)
            return False
        self.state = GateState.STOPPED
        return True

    # ---- output -------------------------------------------------------------------------
    def stale_deadline_ns(self) -> int | None:
        """When the current command goes stale (ns), or None when not ENABLED."""
        if self.state != GateState.ENABLED:
            return None
        return max(self._cmd_ns, self._enable_ns) + int(self.config.cmd_timeout_s * 1e9)

    def step(self, now_ns: int) -> DriveOutput:
        """Freshness check, limits, and the output for one DRIVE_CMD frame."""
        cfg = self.config
        if self.state == GateState.ENABLED and now_ns > self.stale_deadline_ns():
            self.counters.stale_stops += 1
            self._stop(GateState.STOPPED, StopReason.STALE_COMMAND)
        if self.state != GateState.ENABLED:
            return self._stop_output()
        cmd = self._cmd if self._cmd is not None and self._cmd_ns >= self._enable_ns - int(
            cfg.cmd_timeout_s * 1e9) else None
        if cmd is None:  # enabled, no command yet: hold still
            return self._stop_output(enable=True)
        if self._window_start_ns is None or now_ns - self._window_start_ns >= cfg.window_s * 1e9:
            self._window_start_ns = now_ns
            self._window_steer, self._window_throttle = self._steer, self._throttle
        throttle = self._limit_pedal(cmd.throttle, cfg.max_throttle, "throttle_clamped")
        brake = self._limit_pedal(cmd.brake, cfg.max_brake, "brake_clamped")
        steer = _clamp(cmd.steer_rad, -cfg.max_steer_rad, cfg.max_steer_rad)
        if steer != cmd.steer_rad:
            self.counters.steer_clamped += 1
        lo = max(self._steer - cfg.max_steer_step_rad, self._window_steer - cfg.max_steer_window_rad)
        hi = min(self._steer + cfg.max_steer_step_rad, self._window_steer + cfg.max_steer_window_rad)
        if not lo <= steer <= hi:
            self.counters.steer_rate_limited += 1
            steer = _clamp(steer, lo, hi)
        t_hi = min(self._throttle + cfg.max_throttle_step,
                   self._window_throttle + cfg.max_throttle_window_rise)
        if throttle > t_hi:
            self.counters.throttle_rate_limited += 1
            throttle = max(t_hi, 0.0)
        self._throttle, self._steer, self._reverse = throttle, steer, cmd.reverse
        return DriveOutput(throttle, brake, steer, cmd.reverse, cmd.hand_brake, True,
                           self.state, self.reason)

    # ---- internals ----------------------------------------------------------------------
    def _limit_pedal(self, value: float, hi: float, counter: str) -> float:
        out = _clamp(value, 0.0, hi)
        if out != value:
            setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        return out

    def _stop(self, state: GateState, reason: StopReason) -> None:
        if self.state == GateState.ESTOP and state != GateState.ESTOP:
            return  # the e-stop latch wins over everything but reset_estop
        if (state, reason) != (self.state, self.reason):
            log.warning("gate %s -> %s (%s)", self.state.name, state.name, reason.name)
        self.state, self.reason = state, reason
        self._throttle = 0.0

    def _stop_output(self, *, enable: bool = False) -> DriveOutput:
        return DriveOutput(0.0, self.config.stop_brake, self._steer, self._reverse, False,
                           enable, self.state, self.reason)
