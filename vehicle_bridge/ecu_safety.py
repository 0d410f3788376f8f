"""EcuSafety: the car's own rules, independent of the bridge (the second line of defence).

- Silent/stopped by default: actuators stay at throttle 0 / full brake until engaged.
- Engaging needs a rising edge of DRIVE_CMD.ENABLE (a 0 then a 1, the first frame seen never
  counts), mode AUTO, no e-stop, and a fresh controller heartbeat.
- Engaged, it follows DRIVE_CMD (clamped to the car's own limits) and stops (latched until the
  next rising edge) on ENABLE = 0, a command older than ``cmd_timeout_s``, no heartbeat for
  ``heartbeat_timeout_s``, an RX fault, manual mode, or the e-stop (latched until released).
Pure core: ``now_ns`` passed in. Steering in rad, CCW (left) positive.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum

from .errors import ConfigError

log = logging.getLogger(__name__)


class EcuState(IntEnum):
    DISENGAGED = 0
    ENGAGED = 1
    ESTOP = 2


@dataclass(frozen=True, kw_only=True)
class EcuSafetyConfig:
    """Car-side limits: seconds, radians, pedal fractions."""

    cmd_timeout_s: float = 0.1            # PACMod
    heartbeat_timeout_s: float = 0.25     # 5 periods of CTRL_HEARTBEAT (50 ms)
    max_steer_rad: float = 0.5
    stop_brake: float = 1.0

    def __post_init__(self) -> None:
        if min(self.cmd_timeout_s, self.heartbeat_timeout_s, self.max_steer_rad) <= 0 or \
                not 0 < self.stop_brake <= 1:
            raise ConfigError(f"invalid EcuSafetyConfig {self}")


@dataclass(frozen=True, slots=True)
class Actuation:
    """What the car's actuators receive: pedals 0..1, steer target rad (CCW positive)."""

    throttle: float
    brake: float
    steer_rad: float
    reverse: bool
    hand_brake: bool


@dataclass
class EcuSafetyCounters:
    engages: int = 0
    engage_rejected: int = 0
    stale_stops: int = 0
    heartbeat_stops: int = 0
    fault_stops: int = 0
    disable_stops: int = 0
    estops: int = 0
    out_of_range: int = 0


def _clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


class EcuSafety:
    """Car-side engage/stop logic; feed valid decoded frames, call ``step`` each ECU tick."""

    def __init__(self, config: EcuSafetyConfig | None = None) -> None:
        self.config = config or EcuSafetyConfig()
        self.counters = EcuSafetyCounters()
        self.state = EcuState.DISENGAGED
        self.auto_mode = True
        self.last_stop = "not_enabled"
        self.flags = {"HEARTBEAT_LOST": False, "CMD_STALE": False, "CMD_OUT_OF_RANGE": False}
        self._prev_enable: bool | None = None
        self._cmd: Actuation | None = None
        self._cmd_ns: int | None = None
        self._hb_ns: int | None = None
        self._steer = 0.0
        self._reverse = False

    @property
    def engaged(self) -> bool:
        return self.state == EcuState.ENGAGED

    def on_heartbeat(self, now_ns: int) -> None:
        self._hb_ns = now_ns
        self.flags["HEARTBEAT_LOST"] = False

    def on_drive(self, now_ns: int, act: Actuation, enable: bool) -> None:
        """A valid DRIVE_CMD frame."""
        cfg = self.config
        steer = _clamp(act.steer_rad, -cfg.max_steer_rad, cfg.max_steer_rad)
        throttle, brake = _clamp(act.throttle, 0.0, 1.0), _clamp(act.brake, 0.0, 1.0)
        if (steer, throttle, brake) != (act.steer_rad, act.throttle, act.brake):
            self.counters.out_of_range += 1
            self.flags["CMD_OUT_OF_RANGE"] = True
        self._cmd = Actuation(throttle, brake, steer, act.reverse, act.hand_brake)
        self._cmd_ns = now_ns
        self.flags["CMD_STALE"] = False
        rising = self._prev_enable is False and enable
        self._prev_enable = enable
        if not enable and self.state == EcuState.ENGAGED:
            self.counters.disable_stops += 1
            self._disengage("disable_requested")
        elif rising and self.state == EcuState.DISENGAGED:
            blocker = self._engage_blocker(now_ns)
            if blocker:
                self.counters.engage_rejected += 1
                log.warning("ECU engage rejected: %s", blocker)
            else:
                self.counters.engages += 1
                self.state, self.last_stop = EcuState.ENGAGED, ""
                log.info("ECU engaged")

    def on_fault(self, now_ns: int, reason: str) -> None:
        """An RX fault on DRIVE_CMD/CTRL_HEARTBEAT (bad checksums, counter jumps)."""
        if self.state == EcuState.ENGAGED:
            self.counters.fault_stops += 1
            self._disengage(reason)

    def set_mode(self, now_ns: int, auto: bool) -> None:
        """The car's manual/auto switch; manual disengages."""
        self.auto_mode = auto
        if not auto and self.state == EcuState.ENGAGED:
            self._disengage("manual_mode")

    def press_estop(self, now_ns: int) -> None:
        if self.state != EcuState.ESTOP:
            self.counters.estops += 1
            self.state, self.last_stop = EcuState.ESTOP, "estop"
            log.warning("ECU e-stop pressed")

    def release_estop(self, now_ns: int) -> None:
        """Release the e-stop button: DISENGAGED, a new rising enable edge is needed."""
        if self.state == EcuState.ESTOP:
            self.state = EcuState.DISENGAGED
            self._prev_enable = None

    def step(self, now_ns: int) -> Actuation:
        """Timeout checks and the actuation for this tick."""
        cfg = self.config
        if self._cmd_ns is not None and now_ns - self._cmd_ns > cfg.cmd_timeout_s * 1e9:
            self.flags["CMD_STALE"] = True
        if self._hb_ns is not None and now_ns - self._hb_ns > cfg.heartbeat_timeout_s * 1e9:
            self.flags["HEARTBEAT_LOST"] = True
        if self.state == EcuState.ENGAGED:
            if self.flags["CMD_STALE"]:
                self.counters.stale_stops += 1
                self._disengage("cmd_stale")
            elif self.flags["HEARTBEAT_LOST"]:
                self.counters.heartbeat_stops += 1
                self._disengage("heartbeat_lost")
        if self.state != EcuState.ENGAGED or self._cmd is None:
            return Actuation(0.0, cfg.stop_brake, self._steer, self._reverse, False)
        self._steer, self._reverse = self._cmd.steer_rad, self._cmd.reverse
        return self._cmd

    def _engage_blocker(self, now_ns: int) -> str:
        if not self.auto_mode:
            return "manual_mode"
        if self._hb_ns is None or now_ns - self._hb_ns > self.config.heartbeat_timeout_s * 1e9:
            return "no_heartbeat"
        return ""

    def _disengage(self, reason: str) -> None:
        log.warning("ECU disengaged: %s", reason)
        self.state, self.last_stop = EcuState.DISENGAGED, reason
        self._prev_enable = None if reason != "disable_requested" else False
