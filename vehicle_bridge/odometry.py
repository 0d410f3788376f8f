"""Dead-reckoning odometry from wheel speeds and steering (odom frame, base_link).

base_link is the rear-axle midpoint, so the rear wheels' mean surface speed is its speed;
the yaw rate comes from the bicycle (v tan(delta) / L, default), the gyro, or the wheel
speed difference. Each step integrates exactly along an arc of constant speed and yaw rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

YAW_SOURCES = ("steer", "gyro", "wheels")


@dataclass(frozen=True, slots=True)
class Pose2D:
    x_m: float
    y_m: float
    yaw_rad: float


class OdometryIntegrator:
    """Integrates (speed, yaw rate) samples stamped in ns into a planar pose."""

    def __init__(self, *, max_dt_s: float = 0.2) -> None:
        self._max_dt_ns = int(max_dt_s * 1e9)
        self._last_ns: int | None = None
        self.x_m = self.y_m = self.yaw_rad = 0.0
        self.distance_m = 0.0
        self.gaps = 0

    def reset(self, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        self.x_m, self.y_m, self.yaw_rad = x_m, y_m, yaw_rad
        self._last_ns = None
        self.distance_m = 0.0

    def update(self, now_ns: int, speed_mps: float, yaw_rate_radps: float) -> Pose2D:
        """Advance to ``now_ns`` with the speed/yaw rate of this sample (held since the last).
        A gap longer than ``max_dt_s`` is counted and integrated over ``max_dt_s`` only. A
        sample stamped at or before the last one adds nothing and does not move the clock
        back: before, it did, and the interval up to the later stamp was integrated twice (a
        stalled HIL bridge turned 17-20 deg too far at such steps, docs/hil.md)."""
        if self._last_ns is not None and now_ns <= self._last_ns:
            return Pose2D(self.x_m, self.y_m, self.yaw_rad)
        if self._last_ns is not None:
            dt_ns = now_ns - self._last_ns
            if dt_ns > self._max_dt_ns:
                self.gaps += 1
                dt_ns = self._max_dt_ns
            dt = dt_ns / 1e9
            yaw0 = self.yaw_rad
            if abs(yaw_rate_radps) < 1e-9:
                self.x_m += speed_mps * dt * math.cos(yaw0)
                self.y_m += speed_mps * dt * math.sin(yaw0)
            else:
                yaw1 = yaw0 + yaw_rate_radps * dt
                r = speed_mps / yaw_rate_radps
                self.x_m += r * (math.sin(yaw1) - math.sin(yaw0))
                self.y_m -= r * (math.cos(yaw1) - math.cos(yaw0))
                self.yaw_rad = math.atan2(math.sin(yaw1), math.cos(yaw1))
            self.distance_m += abs(speed_mps) * dt
        self._last_ns = now_ns
        return Pose2D(self.x_m, self.y_m, self.yaw_rad)
