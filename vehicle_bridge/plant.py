"""The car the ECU drives: a ``Plant`` seam and the built-in kinematic plant.

KinematicPlant implements the project's shared powertrain model (docs/can.md):
target speed throttle * MAX_SPEED_MPS signed by gear, acceleration-limited; brake b
decelerates at b * 3 m/s^2 and overrides throttle; coast-down 0.5 m/s^2; hand brake 3 m/s^2;
the gear follows ``reverse`` only below 0.05 m/s (otherwise the car brakes to a stop first);
a rate-limited steering servo; a kinematic bicycle about base_link (rear-axle midpoint) in the
odom frame (x east, y north, yaw CCW from +x). A twin-backed plant comes later.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from .ecu_safety import Actuation
from .errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class PowertrainConfig:
    """Scale-car constants (SI)."""

    WHEELBASE_M: float = 0.325
    TRACK_M: float = 0.20
    MAX_STEER_RAD: float = 0.5
    STEER_RATE_RADPS: float = 4.0
    MAX_SPEED_MPS: float = 1.0
    DRIVE_ACCEL_MPS2: float = 1.5
    BRAKE_DECEL_MPS2: float = 3.0
    COAST_DECEL_MPS2: float = 0.5
    HAND_BRAKE_DECEL_MPS2: float = 3.0
    GEAR_SWITCH_SPEED_MPS: float = 0.05
    BATTERY_FULL_V: float = 8.4
    BATTERY_EMPTY_V: float = 6.8
    BATTERY_CAPACITY_AH: float = 2.0
    IDLE_CURRENT_A: float = 0.3
    DRIVE_CURRENT_A: float = 4.0
    INTERNAL_RESISTANCE_OHM: float = 0.05

    def __post_init__(self) -> None:
        if min(self.WHEELBASE_M, self.TRACK_M, self.MAX_SPEED_MPS, self.BATTERY_CAPACITY_AH) <= 0:
            raise ConfigError(f"invalid PowertrainConfig {self}")


@dataclass(frozen=True, slots=True)
class PlantState:
    """True state of the car (odom frame, base_link)."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float          # signed, forward positive
    steer_rad: float          # bicycle angle, CCW positive
    reverse_gear: bool
    yaw_rate_radps: float
    wheel_speed_rl_mps: float
    wheel_speed_rr_mps: float
    battery_v: float
    battery_a: float
    state_of_charge: float    # 0..1
    hand_brake: bool


class Plant(ABC):
    """The seam between the ECU and whatever moves: kinematic model or the twin's car."""

    @abstractmethod
    def step(self, dt_s: float, act: Actuation) -> None:
        """Advance the plant by ``dt_s`` seconds under actuation ``act``."""

    @abstractmethod
    def state(self) -> PlantState:
        """The current true state."""


def _approach(value: float, target: float, max_delta: float) -> float:
    if value < target:
        return min(value + max_delta, target)
    return max(value - max_delta, target)


class KinematicPlant(Plant):
    """Powertrain model + kinematic bicycle, integrated exactly over arcs per step."""

    def __init__(self, config: PowertrainConfig | None = None, *, x_m: float = 0.0,
                 y_m: float = 0.0, yaw_rad: float = 0.0, speed_mps: float = 0.0,
                 steer_rad: float = 0.0, state_of_charge: float = 1.0) -> None:
        self.config = config or PowertrainConfig()
        self._x, self._y, self._yaw = x_m, y_m, yaw_rad
        self._v = speed_mps
        self._steer = steer_rad
        self._reverse = speed_mps < 0.0
        self._hand_brake = False
        self._soc = state_of_charge
        self._current = self.config.IDLE_CURRENT_A

    def step(self, dt_s: float, act: Actuation) -> None:
        c = self.config
        target_steer = max(-c.MAX_STEER_RAD, min(c.MAX_STEER_RAD, act.steer_rad))
        self._steer = _approach(self._steer, target_steer, c.STEER_RATE_RADPS * dt_s)
        self._hand_brake = act.hand_brake
        if act.reverse != self._reverse and abs(self._v) < c.GEAR_SWITCH_SPEED_MPS:
            self._reverse = act.reverse
        v0 = self._v
        if act.hand_brake:
            self._v = _approach(v0, 0.0, c.HAND_BRAKE_DECEL_MPS2 * dt_s)
        elif act.reverse != self._reverse:
            self._v = _approach(v0, 0.0, c.BRAKE_DECEL_MPS2 * dt_s)
        elif act.brake > 0.0:
            self._v = _approach(v0, 0.0, act.brake * c.BRAKE_DECEL_MPS2 * dt_s)
        elif act.throttle > 0.0:
            target = act.throttle * c.MAX_SPEED_MPS * (-1.0 if self._reverse else 1.0)
            self._v = _approach(v0, target, c.DRIVE_ACCEL_MPS2 * dt_s)
        else:
            self._v = _approach(v0, 0.0, c.COAST_DECEL_MPS2 * dt_s)
        if abs(self._v) < 1e-9:
            self._v = 0.0
        v = 0.5 * (v0 + self._v)
        omega = v * math.tan(self._steer) / c.WHEELBASE_M
        if abs(omega) < 1e-9:
            self._x += v * dt_s * math.cos(self._yaw)
            self._y += v * dt_s * math.sin(self._yaw)
        else:
            yaw1 = self._yaw + omega * dt_s
            self._x += v / omega * (math.sin(yaw1) - math.sin(self._yaw))
            self._y -= v / omega * (math.cos(yaw1) - math.cos(self._yaw))
            self._yaw = math.atan2(math.sin(yaw1), math.cos(yaw1))
        drive = act.throttle if not (act.brake > 0 or act.hand_brake) else 0.0
        self._current = c.IDLE_CURRENT_A + c.DRIVE_CURRENT_A * drive
        self._soc = max(0.0, self._soc - self._current * dt_s / (c.BATTERY_CAPACITY_AH * 3600.0))

    def state(self) -> PlantState:
        c = self.config
        omega = self._v * math.tan(self._steer) / c.WHEELBASE_M
        half = 0.5 * c.TRACK_M * omega
        volts = c.BATTERY_EMPTY_V + (c.BATTERY_FULL_V - c.BATTERY_EMPTY_V) * self._soc \
            - c.INTERNAL_RESISTANCE_OHM * self._current
        return PlantState(self._x, self._y, self._yaw, self._v, self._steer, self._reverse, omega,
                          self._v - half, self._v + half, volts, self._current, self._soc,
                          self._hand_brake)
