"""EcuCore: the car side of the protocol (an emulator for HIL), and its runner.

It decodes DRIVE_CMD / CTRL_HEARTBEAT with the same RX checks as the bridge, applies the
car's own rules (EcuSafety: silent/stopped until a rising enable edge, stops on a lost
heartbeat or a stale command), drives a ``Plant`` and produces VEHICLE_STATUS, WHEEL_ODOM,
BATTERY and FAULTS at their DBC periods. "Silent until enabled" means the actuators: status
frames are always sent so the bridge can see the car. Pure core: ``now_ns`` passed in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from .bus import BusConfig
from .codec import CanCodec, CanFrame
from .ecu_safety import Actuation, EcuSafety, EcuSafetyConfig, EcuState
from .errors import ConfigError
from .plant import KinematicPlant, Plant, PlantState
from .runner import CoreRunner
from .rx import RxConfig, RxMonitor

log = logging.getLogger(__name__)

ECU_TX_MESSAGES = ("VEHICLE_STATUS", "WHEEL_ODOM", "BATTERY", "FAULTS")
ECU_RX_MESSAGES = ("DRIVE_CMD", "CTRL_HEARTBEAT")
FEEDBACK_MESSAGES = ("VEHICLE_STATUS", "WHEEL_ODOM")
LOW_BATTERY_SOC = 0.15


@dataclass(frozen=True, kw_only=True)
class EcuConfig:
    """ECU emulator parameters (s)."""

    safety: EcuSafetyConfig = field(default_factory=EcuSafetyConfig)
    rx: RxConfig = field(default_factory=RxConfig)
    plant_step_s: float = 0.005
    dbc_path: str | None = None
    periods_s: tuple[tuple[str, float], ...] = ()   # frame periods overriding the DBC (rates.py)
    tick_on_command: bool = False   # apply each valid DRIVE_CMD at once (a coarse plant step)
    feedback_on_state: bool = False  # send status + odometry when the plant reports a new state

    def __post_init__(self) -> None:
        if not 0 < self.plant_step_s <= 0.05:
            raise ConfigError("plant_step_s must lie in (0, 0.05] s")


class EcuCore:
    """The car's ECU: CAN in, plant actuation, CAN feedback out."""

    def __init__(self, plant: Plant | None = None, config: EcuConfig | None = None,
                 codec: CanCodec | None = None) -> None:
        self.config = config or EcuConfig()
        self.codec = codec or CanCodec(self.config.dbc_path, dict(self.config.periods_s))
        self.plant = plant if plant is not None else KinematicPlant()
        self.safety = EcuSafety(self.config.safety)
        self.rx = RxMonitor(self.codec, ECU_RX_MESSAGES, self.config.rx)
        self._periods_ns = {n: int(self.codec.period_s(n) * 1e9) for n in ECU_TX_MESSAGES}
        self._next_ns: dict[str, int] | None = None
        self._counters = {n: 0 for n in ECU_TX_MESSAGES}
        self._plant_ns: int | None = None
        self._step_ns = int(self.config.plant_step_s * 1e9)
        self.last_actuation = Actuation(0.0, self.config.safety.stop_brake, 0.0, False, False)
        self._command_pending = False
        self._feedback_pending = False
        self._last_feedback_ns: int | None = None

    # ---- inputs -------------------------------------------------------------------------
    def on_can_frame(self, now_ns: int, arbitration_id: int, data: bytes) -> None:
        frame = self.rx.on_frame(now_ns, arbitration_id, data)
        if not frame.valid:
            return
        s = frame.signals
        if frame.name == "DRIVE_CMD":
            act = Actuation(s["THROTTLE"], s["BRAKE"], s["STEER_ANGLE_CMD"], s["REVERSE"] > 0.5,
                            s["HAND_BRAKE"] > 0.5)
            self.safety.on_drive(now_ns, act, s["ENABLE"] > 0.5)
            self._command_pending = self.config.tick_on_command
        elif frame.name == "CTRL_HEARTBEAT":
            self.safety.on_heartbeat(now_ns)

    def on_plant_state(self, now_ns: int) -> None:
        """The plant has a new state: with ``feedback_on_state`` its VEHICLE_STATUS and
        WHEEL_ODOM go out at the next tick (at least half a period after the last ones)."""
        if self.config.feedback_on_state:
            self._feedback_pending = True

    def press_estop(self, now_ns: int) -> None:
        self.safety.press_estop(now_ns)

    def release_estop(self, now_ns: int) -> None:
        self.safety.release_estop(now_ns)

    def set_mode(self, now_ns: int, auto: bool) -> None:
        self.safety.set_mode(now_ns, auto)

    # ---- output -------------------------------------------------------------------------
    def next_deadline_ns(self) -> int:
        if self._next_ns is None or self._plant_ns is None or self._command_pending:
            return 0
        deadline = min(min(self._next_ns.values()), self._plant_ns + self._step_ns)
        if self._feedback_pending:
            deadline = min(deadline, self._early_feedback_ns())
        return deadline

    def _early_feedback_ns(self) -> int:
        last = self._last_feedback_ns
        return 0 if last is None else last + self._periods_ns["WHEEL_ODOM"] // 2

    def tick(self, now_ns: int) -> list[CanFrame]:
        """Safety checks, plant integration up to ``now_ns``, and the frames due."""
        if self._next_ns is None:
            self._next_ns = {n: now_ns for n in ECU_TX_MESSAGES}
        if self._plant_ns is None:
            self._plant_ns = now_ns
        problems = self.rx.problems(now_ns)
        bad = [n for n, p in problems.items() if p == "errors"]
        if bad:
            self.safety.on_fault(now_ns, f"{bad[0]}:errors")
        act = self.safety.step(now_ns)
        self.last_actuation = act
        while now_ns - self._plant_ns >= self._step_ns:
            self.plant.step(self._step_ns / 1e9, act)
            self._plant_ns += self._step_ns
        if self._command_pending:  # a new command reaches the plant now, not at the next step
            self._command_pending = False
            self.plant.step(0.0, act)
        frames = []
        if self._feedback_pending and now_ns >= self._early_feedback_ns():
            self._feedback_pending = False
            for name in FEEDBACK_MESSAGES:
                self._next_ns[name] = min(self._next_ns[name], now_ns)
        for name in ECU_TX_MESSAGES:
            if now_ns >= self._next_ns[name]:
                frames.append(self._encode(name, self._signals(name)))
                self._next_ns[name] = now_ns + self._periods_ns[name]
                if name == "WHEEL_ODOM":
                    self._last_feedback_ns = now_ns
        return frames

    def _signals(self, name: str) -> dict[str, float]:
        st = self.plant.state()
        safety = self.safety
        if name == "VEHICLE_STATUS":
            return {"SPEED": st.speed_mps, "STEER_ANGLE": st.steer_rad,
                    "GEAR": 1 if st.reverse_gear else 0, "MODE": 1 if safety.auto_mode else 0,
                    "ESTOP": safety.state == EcuState.ESTOP, "ENABLED": safety.engaged,
                    "HAND_BRAKE_ACTIVE": st.hand_brake}
        if name == "WHEEL_ODOM":
            return {"WHEEL_SPEED_RL": st.wheel_speed_rl_mps, "WHEEL_SPEED_RR": st.wheel_speed_rr_mps,
                    "YAW_RATE": st.yaw_rate_radps}
        if name == "BATTERY":
            return {"VOLTAGE": st.battery_v, "CURRENT": st.battery_a,
                    "STATE_OF_CHARGE": st.state_of_charge}
        rx = self.rx.counters
        return {**{k: float(v) for k, v in safety.flags.items()},
                "CMD_CHECKSUM": rx.bad_checksum > 0, "CMD_COUNTER": rx.counter_jumps > 0,
                "ESTOP_PRESSED": safety.state == EcuState.ESTOP,
                "LOW_BATTERY": st.state_of_charge < LOW_BATTERY_SOC,
                "MANUAL_OVERRIDE": not safety.auto_mode,
                "RX_BAD_CHECKSUM_COUNT": min(rx.bad_checksum, 255),
                "RX_COUNTER_JUMP_COUNT": min(rx.counter_jumps, 255),
                "RX_TIMEOUT_COUNT": min(rx.timeouts, 255)}

    def _encode(self, name: str, signals: dict) -> CanFrame:
        counter = self._counters[name]
        self._counters[name] = (counter + 1) % 16
        return self.codec.encode(name, signals, counter)


class EcuRunner(CoreRunner):
    """EcuCore over a python-can bus (the car side of a HIL run)."""

    def __init__(self, bus_config: BusConfig, core: EcuCore | None = None, **kwargs: Any) -> None:
        core = core or EcuCore()
        super().__init__(core, bus_config, tx_ids=[core.codec.frame_id(n) for n in ECU_TX_MESSAGES],
                         name="ecu", **kwargs)

    def press_estop(self) -> None:
        self.call(self.core.press_estop)

    def release_estop(self) -> None:
        self.call(self.core.release_estop)

    def set_mode(self, auto: bool) -> None:
        self.call(self.core.set_mode, auto)

    def plant_state(self) -> PlantState:
        with self._lock:
            return self.core.plant.state()
