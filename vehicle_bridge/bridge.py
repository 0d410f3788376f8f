"""BridgeCore: controller commands -> SafetyGate -> DRIVE_CMD frames; CAN feedback -> state.

Pure core (no transport): feed it ``on_command`` / ``on_enable`` / ``on_can_frame`` and call
``tick(now_ns)`` at or after ``next_deadline_ns()``; it returns the frames to send. The drive
frame is produced by this tick after the gate's freshness check (never by a kernel periodic
task). Commands use the CARLA convention (steer > 0 turns right); on the wire the steering is
the bicycle angle, CCW positive: delta = -steer * max_steer_rad.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from .codec import CanCodec, CanFrame
from .odometry import YAW_SOURCES, OdometryIntegrator
from .rx import RxConfig, RxMonitor
from .safety import DriveCommand, GateConfig, GateState, SafetyGate, StopReason
from .errors import ConfigError

log = logging.getLogger(__name__)

TX_MESSAGES = ("DRIVE_CMD", "CTRL_HEARTBEAT")
RX_MESSAGES = ("VEHICLE_STATUS", "WHEEL_ODOM", "BATTERY", "FAULTS")


@dataclass(frozen=True, kw_only=True)
class BridgeConfig:
    """Bridge parameters; lengths in m, angles in rad, times in s."""

    gate: GateConfig = field(default_factory=GateConfig)
    rx: RxConfig = field(default_factory=RxConfig)
    monitored: tuple[str, ...] = RX_MESSAGES
    max_steer_rad: float = 0.5              # CARLA steer 1.0 <-> this bicycle angle
    wheelbase_m: float = 0.325
    track_m: float = 0.20
    yaw_source: str = "steer"
    car_engage_grace_s: float = 0.3         # the car must report ENABLED within this
    max_consecutive_tx_errors: int = 5
    dbc_path: str | None = None
    periods_s: tuple[tuple[str, float], ...] = ()   # frame periods overriding the DBC (rates.py)
    drive_on_command: bool = False   # a fresh command is sent at once (>= half a period apart)

    def __post_init__(self) -> None:
        if self.yaw_source not in YAW_SOURCES:
            raise ConfigError(f"yaw_source must be one of {YAW_SOURCES}")
        if not set(self.monitored) <= set(RX_MESSAGES):
            raise ConfigError(f"monitored must be a subset of {RX_MESSAGES}")
        if min(self.max_steer_rad, self.wheelbase_m, self.track_m, self.car_engage_grace_s) <= 0:
            raise ConfigError(f"invalid BridgeConfig {self}")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The car as the bridge sees it (odom frame, base_link = rear-axle midpoint)."""

    stamp_ns: int
    valid: bool                 # every monitored message fresh and error-free
    speed_mps: float
    steer_rad: float
    reverse_gear: bool
    auto_mode: bool
    estop: bool
    car_enabled: bool
    x_m: float
    y_m: float
    yaw_rad: float
    yaw_rate_radps: float
    wheel_speed_rl_mps: float
    wheel_speed_rr_mps: float
    battery_v: float
    battery_a: float
    state_of_charge: float
    faults: tuple[str, ...]
    gate_state: GateState
    stop_reason: StopReason


class BridgeCore:
    """The bridge's pure core."""

    def __init__(self, config: BridgeConfig | None = None, codec: CanCodec | None = None) -> None:
        self.config = config or BridgeConfig()
        self.codec = codec or CanCodec(self.config.dbc_path, dict(self.config.periods_s))
        self.gate = SafetyGate(self.config.gate)
        self.rx = RxMonitor(self.codec, self.config.monitored, self.config.rx)
        # integrate whole steps while WHEEL_ODOM is healthy: the gap bound is its RX timeout
        # (0.2 s at the DBC's 20 ms; longer for the slower rate profiles, rates.py)
        odom_gap_s = self.rx.timeout_s("WHEEL_ODOM") if "WHEEL_ODOM" in self.config.monitored else 0.2
        self.odometry = OdometryIntegrator(max_dt_s=odom_gap_s)
        self._drive_period_ns = int(self.codec.period_s("DRIVE_CMD") * 1e9)
        self._hb_period_ns = int(self.codec.period_s("CTRL_HEARTBEAT") * 1e9)
        self._next_drive_ns: int | None = None
        self._last_drive_ns: int | None = None
        self._command_pending = False
        self.on_odometry = None   # optional callable(), run after each odometry update (node hook)
        self._next_hb_ns: int | None = None
        self._counters = {name: 0 for name in TX_MESSAGES}
        self._last_sent_enable = False
        self._enable_ns = 0
        self._tx_error_run = 0
        self.bus_errors = 0
        self._status: dict[str, float] = {}
        self._odom: dict[str, float] = {}
        self._battery: dict[str, float] = {}
        self._faults: dict[str, float] = {}
        self._stamp_ns = 0
        self._rx_problem = "not_started"

    # ---- inputs -------------------------------------------------------------------------
    def on_command(self, now_ns: int, throttle: float, steer: float, brake: float,
                   reverse: bool = False, hand_brake: bool = False) -> bool:
        """A controller command (CARLA convention). False if rejected (non-finite)."""
        cmd = DriveCommand(float(throttle), float(brake), -float(steer) * self.config.max_steer_rad,
                           bool(reverse), bool(hand_brake))
        ok = self.gate.on_command(now_ns, cmd)
        if ok and self.config.drive_on_command:
            self._command_pending = True
        return ok

    def on_enable(self, now_ns: int, enable: bool) -> bool:
        """Explicit enable/disable from the controller; refused while feedback is unhealthy,
        the car is in manual mode, or the car's e-stop is active."""
        blocker = self.rx.check(now_ns)
        if not blocker and self._status.get("MODE", 1.0) < 0.5:
            blocker = "car in manual mode"
        if not blocker and self._status.get("ESTOP", 0.0) > 0.5:
            blocker = "car e-stop active"
        ok = self.gate.on_enable(now_ns, enable, blocked_by=blocker)
        if ok:
            self._enable_ns = now_ns
        return ok

    def on_estop(self, now_ns: int) -> None:
        """Latch the e-stop (from the operator / key space)."""
        self.gate.on_estop(now_ns)

    def reset_estop(self, now_ns: int) -> bool:
        """Clear the latch (refused while the car's own e-stop is active); enable again after."""
        blocker = "car e-stop active" if self._status.get("ESTOP", 0.0) > 0.5 else ""
        return self.gate.reset_estop(now_ns, blocked_by=blocker)

    def on_liveliness(self, now_ns: int, alive: bool) -> None:
        """Controller liveliness (e.g. its Zenoh liveliness token) appeared/disappeared."""
        self.gate.on_liveliness(now_ns, alive)

    def on_tx_result(self, now_ns: int, ok: bool) -> None:
        """The runner reports each send; a run of failures is a bus fault and a stop."""
        if ok:
            self._tx_error_run = 0
            return
        self.bus_errors += 1
        self._tx_error_run += 1
        if self._tx_error_run >= self.config.max_consecutive_tx_errors:
            self.gate.on_fault(now_ns, StopReason.BUS_ERROR)

    def on_can_frame(self, now_ns: int, arbitration_id: int, data: bytes) -> None:
        """One received frame; bad ones are counted by the RX monitor."""
        frame = self.rx.on_frame(now_ns, arbitration_id, data)
        if not frame.valid:
            return
        self._stamp_ns = now_ns
        if frame.name == "VEHICLE_STATUS":
            self._status = dict(frame.signals)
            if frame.signals["ESTOP"] > 0.5:
                self.gate.on_estop(now_ns, StopReason.CAR_ESTOP)
            elif frame.signals["MODE"] < 0.5:
                self.gate.on_stop(now_ns, StopReason.MANUAL_MODE)
        elif frame.name == "WHEEL_ODOM":
            self._odom = dict(frame.signals)
            self.odometry.update(now_ns, self._speed(), self._yaw_rate())
            if self.on_odometry is not None:
                self.on_odometry()
        elif frame.name == "BATTERY":
            self._battery = dict(frame.signals)
        elif frame.name == "FAULTS":
            self._faults = dict(frame.signals)

    # ---- output -------------------------------------------------------------------------
    def next_deadline_ns(self) -> int:
        """The latest time (ns) by which ``tick`` must be called next."""
        if self._next_drive_ns is None:
            return 0
        deadline = min(self._next_drive_ns, self._next_hb_ns)
        if self._command_pending:
            deadline = min(deadline, self._early_drive_ns())
        stale = self.gate.stale_deadline_ns()
        if stale is not None:
            deadline = min(deadline, stale + 1)
        return deadline

    def tick(self, now_ns: int) -> list[CanFrame]:
        """RX and car checks, then the frames due now (DRIVE_CMD, CTRL_HEARTBEAT)."""
        if self._next_drive_ns is None:
            self._next_drive_ns = self._next_hb_ns = now_ns
        self._rx_problem = self.rx.check(now_ns)
        gate = self.gate
        if self._rx_problem:
            gate.on_fault(now_ns, StopReason.RX_FAULT)
        elif (gate.state == GateState.ENABLED and self._status.get("ENABLED", 0.0) < 0.5
              and now_ns - self._enable_ns > self.config.car_engage_grace_s * 1e9):
            gate.on_stop(now_ns, StopReason.CAR_DISENGAGED)
        stale = gate.stale_deadline_ns()
        # a stop goes out at once: stale command, or any stop/fault since the last drive frame
        stop_pending = self._last_sent_enable and (stale is None or now_ns > stale
                                                   or gate.state != GateState.ENABLED)
        frames: list[CanFrame] = []
        early = self._command_pending and now_ns >= self._early_drive_ns()
        if now_ns >= self._next_drive_ns or stop_pending or early:
            frames.append(self.drive_frame(now_ns))
            self._next_drive_ns = now_ns + self._drive_period_ns
            self._last_drive_ns = now_ns
            self._command_pending = False
        if now_ns >= self._next_hb_ns:
            frames.append(self._encode("CTRL_HEARTBEAT", {"CTRL_STATE": int(gate.state),
                                                          "STOP_REASON": int(gate.reason)}))
            self._next_hb_ns = now_ns + self._hb_period_ns
        return frames

    def drive_frame(self, now_ns: int) -> CanFrame:
        """Step the gate and encode its DRIVE_CMD."""
        out = self.gate.step(now_ns)
        self._last_sent_enable = out.enable
        return self._encode("DRIVE_CMD", {
            "THROTTLE": out.throttle, "BRAKE": out.brake, "STEER_ANGLE_CMD": out.steer_rad,
            "ENABLE": out.enable, "REVERSE": out.reverse, "HAND_BRAKE": out.hand_brake})

    def stop_frames(self) -> list[CanFrame]:
        """Frames that leave the car safe: a disable/full-brake DRIVE_CMD (used on exit)."""
        self.gate.on_enable(0, False)
        return [self.drive_frame(0)]

    def vehicle_state(self) -> VehicleState:
        s, o, b = self._status, self._odom, self._battery
        faults = tuple(sorted(k for k, v in self._faults.items()
                              if not k.endswith("_COUNT") and v > 0.5))
        return VehicleState(
            self._stamp_ns, not self._rx_problem, self._speed(), s.get("STEER_ANGLE", 0.0),
            s.get("GEAR", 0.0) > 0.5, s.get("MODE", 0.0) > 0.5, s.get("ESTOP", 0.0) > 0.5,
            s.get("ENABLED", 0.0) > 0.5, self.odometry.x_m, self.odometry.y_m,
            self.odometry.yaw_rad, self._yaw_rate(), o.get("WHEEL_SPEED_RL", 0.0),
            o.get("WHEEL_SPEED_RR", 0.0), b.get("VOLTAGE", math.nan), b.get("CURRENT", math.nan),
            b.get("STATE_OF_CHARGE", math.nan), faults, self.gate.state, self.gate.reason)

    def diagnostics(self) -> dict[str, int | str]:
        """Flat counters for /diagnostics (meanings in docs/can.md)."""
        rx, g, c = self.rx.counters, self.gate.counters, self.codec.stats
        return {
            "gate_state": self.gate.state.name, "stop_reason": self.gate.reason.name,
            "rx_problem": self._rx_problem, "rx_frames": rx.frames,
            "bad_checksum": rx.bad_checksum, "bad_length": rx.bad_length,
            "counter_jumps": rx.counter_jumps, "unknown_ids": rx.unknown_id,
            "rx_timeouts": rx.timeouts, "stale": g.stale_stops, "nan_rejected": g.nan_rejected,
            "liveliness_stops": g.liveliness_stops, "fault_stops": g.fault_stops,
            "estops": g.estops, "enables": g.enables, "enable_rejected": g.enable_rejected,
            "steer_clamped": g.steer_clamped, "throttle_clamped": g.throttle_clamped,
            "brake_clamped": g.brake_clamped, "steer_rate_limited": g.steer_rate_limited,
            "throttle_rate_limited": g.throttle_rate_limited, "bus_errors": self.bus_errors,
            "odom_gaps": self.odometry.gaps, "tx_clamped_signals": c.clamped_signals,
        }

    # ---- internals ----------------------------------------------------------------------
    def _early_drive_ns(self) -> int:
        """Earliest time a command may go out ahead of the grid: half a period after the last."""
        return 0 if self._last_drive_ns is None else self._last_drive_ns + self._drive_period_ns // 2

    def _encode(self, name: str, signals: dict) -> CanFrame:
        counter = self._counters[name]
        self._counters[name] = (counter + 1) % 16
        return self.codec.encode(name, signals, counter)

    def _speed(self) -> float:
        if self._odom:
            return 0.5 * (self._odom["WHEEL_SPEED_RL"] + self._odom["WHEEL_SPEED_RR"])
        return self._status.get("SPEED", 0.0)

    def _yaw_rate(self) -> float:
        src = self.config.yaw_source
        if src == "gyro":
            return self._odom.get("YAW_RATE", 0.0)
        if src == "wheels" and self._odom:
            return (self._odom["WHEEL_SPEED_RR"] - self._odom["WHEEL_SPEED_RL"]) / self.config.track_m
        return self._speed() * math.tan(self._status.get("STEER_ANGLE", 0.0)) / self.config.wheelbase_m
