"""A pure-numpy plant: the shared powertrain model + kinematic bicycle at the control rate.

A test double of the twin (which implements the same model in PyBullet), used by tests and
benchmarks so that CO can be exercised closed loop without the twin, and CO's predictor of
where the car will be when a delayed command acts (``COConfig.actuation_delay_s``).
Integrates at ``physics_hz`` (240 Hz) inside each ``step(command, dt)``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from icoil.co.lowlevel import Command

__all__ = ["PlantConfig", "BicyclePlant"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlantConfig:
    WHEELBASE_M: float = 0.325
    MAX_STEER_RAD: float = 0.5
    STEER_RATE_RPS: float = 4.0
    MAX_SPEED_MPS: float = 1.0
    DRIVE_ACCEL_MPS2: float = 1.5
    BRAKE_DECEL_MPS2: float = 3.0
    COAST_DECEL_MPS2: float = 0.5
    GEAR_SWITCH_SPEED_MPS: float = 0.05
    physics_hz: int = 240


def _toward(v: float, target: float, max_step: float) -> float:
    return target if abs(target - v) <= max_step else v + math.copysign(max_step, target - v)


class BicyclePlant:
    """State: x, y, yaw (odom, base_link), v (signed m/s), delta (rad), gear (+1/-1)."""

    def __init__(self, x: float, y: float, yaw: float, cfg: PlantConfig = PlantConfig()):
        self.cfg = cfg
        self.x, self.y, self.yaw, self.v, self.delta, self.gear = x, y, yaw, 0.0, 0.0, 1

    @property
    def state(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw, self.v, self.delta])

    def step(self, cmd: Command, dt_s: float = 0.05) -> None:
        c = self.cfg
        h = 1.0 / c.physics_hz
        for _ in range(max(1, int(round(dt_s * c.physics_hz)))):
            want = -1 if cmd.reverse else 1
            if want != self.gear and abs(self.v) < c.GEAR_SWITCH_SPEED_MPS:
                self.gear = want
            if cmd.hand_brake or want != self.gear:
                self.v = _toward(self.v, 0.0, c.BRAKE_DECEL_MPS2 * h)
            elif cmd.brake > 0.0:
                self.v = _toward(self.v, 0.0, cmd.brake * c.BRAKE_DECEL_MPS2 * h)
            elif cmd.throttle > 0.0:
                self.v = _toward(self.v, self.gear * cmd.throttle * c.MAX_SPEED_MPS,
                                 c.DRIVE_ACCEL_MPS2 * h)
            else:
                self.v = _toward(self.v, 0.0, c.COAST_DECEL_MPS2 * h)
            target = -float(np.clip(cmd.steer, -1, 1)) * c.MAX_STEER_RAD
            self.delta = _toward(self.delta, target, c.STEER_RATE_RPS * h)
            self.x += self.v * math.cos(self.yaw) * h
            self.y += self.v * math.sin(self.yaw) * h
            self.yaw += self.v * math.tan(self.delta) / c.WHEELBASE_M * h
