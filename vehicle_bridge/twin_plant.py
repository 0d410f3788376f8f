"""KeyspacePlant: the ECU's plant is the twin's car, reached over the key space.

The ECU's safety layer decides the actuation (``Actuation``: pedals, steering angle, gear,
hand brake); this plant turns it into an ackermann_msgs/AckermannDriveStamped on
``<ns>/plant/actuation`` and reads the true state back from ``<ns>/plant/state``
(icoil_msgs/VehicleStatus), and the car's gyro, its true yaw rate, from ``<ns>/plant/imu``
(sensor_msgs/Imu angular_velocity.z; WHEEL_ODOM.YAW_RATE and the rear wheel speeds follow it;
without a fresh IMU sample the yaw rate is the bicycle's v tan(delta) / L). The twin's own
powertrain applies the model's limits (twin/plant.py), so this side does no dynamics.

Actuation -> AckermannDrive (``actuation_to_drive``), the shared powertrain model spelled as a
target and an acceleration bound:

| actuation | speed (m/s) | acceleration (m/s^2) |
|---|---|---|
| hand brake | 0 | 3.0 (hand-brake decel) |
| brake b > 0 | 0 | b * 3.0 |
| throttle t > 0 | +-t * 1.0 (sign: reverse gear) | 1.5 |
| neither | 0 | 0.5 (coast) |

``jerk`` carries the gear request (+1 forward, -1 reverse) so the twin's gear follows the
REVERSE bit even at standstill; steering_angle is the bicycle angle (CCW+), and
steering_angle_velocity the servo's rate limit.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from keyspace import msgs
from keyspace.node import MessageInfo, Node

from .ecu_safety import Actuation
from .plant import Plant, PlantState, PowertrainConfig
from keyspace.topics import PLANT_ACTUATION, PLANT_IMU, PLANT_STATE

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class DriveTarget:
    """What goes into one AckermannDrive."""

    speed_mps: float
    accel_mps2: float
    steer_rad: float
    steer_rate_radps: float
    reverse: bool


def actuation_to_drive(act: Actuation, config: PowertrainConfig | None = None) -> DriveTarget:
    """The table in the module docstring."""
    c = config or PowertrainConfig()
    steer = max(-c.MAX_STEER_RAD, min(c.MAX_STEER_RAD, act.steer_rad))
    if act.hand_brake:
        speed, accel = 0.0, c.HAND_BRAKE_DECEL_MPS2
    elif act.brake > 0.0:
        speed, accel = 0.0, min(1.0, act.brake) * c.BRAKE_DECEL_MPS2
    elif act.throttle > 0.0:
        speed = min(1.0, act.throttle) * c.MAX_SPEED_MPS * (-1.0 if act.reverse else 1.0)
        accel = c.DRIVE_ACCEL_MPS2
    else:
        speed, accel = 0.0, c.COAST_DECEL_MPS2
    return DriveTarget(speed, accel, steer, c.STEER_RATE_RADPS, act.reverse)


class KeyspacePlant(Plant):
    """Plant seam for ``icoil ecu --plant twin``; thread-safe (the runner steps it, Zenoh
    threads deliver the state)."""

    def __init__(self, node: Node, namespace: str, config: PowertrainConfig | None = None, *,
                 republish_s: float = 0.05, stale_after_s: float = 0.5) -> None:
        self.config = config or PowertrainConfig()
        self._pub = node.create_publisher(PLANT_ACTUATION.resolve(namespace), PLANT_ACTUATION.typename)
        # Newest sample only: on a slow ECU (the emulated HIL guest) a callback per sample fell
        # behind and the ECU reported the twin's speed 4 s late, so the bridge's odometry stood
        # while the car drove (docs/hil.md). Older states are worth nothing to the plant.
        self._sub = node.create_subscription(PLANT_STATE.resolve(namespace), PLANT_STATE.typename, self._on_state,
                                             latest_only=True)
        self._sub_imu = node.create_subscription(PLANT_IMU.resolve(namespace), PLANT_IMU.typename, self._on_imu,
                                                 latest_only=True)
        self._lock = threading.Lock()
        self._republish_ns = int(republish_s * 1e9)
        self._stale_ns = int(stale_after_s * 1e9)
        self._last: DriveTarget | None = None
        self._last_pub_ns = 0
        self._state_ns = 0
        self._imu_ns: int | None = None
        self._gyro_z = 0.0
        self._v = self._steer = 0.0
        self._reverse = False
        self._volts = self.config.BATTERY_FULL_V
        self._current = self.config.IDLE_CURRENT_A
        self._soc = 1.0
        self._hand_brake = False
        self.on_new_state = None   # optional callable(), run (the subscription's thread) after each new state
        self.published = 0
        self.states = 0
        self.imu_samples = 0
        self.stale_steps = 0

    def _on_state(self, msg, info: MessageInfo) -> None:
        values = (msg.speed_mps, msg.steering_angle_rad)
        if not all(math.isfinite(v) for v in values):
            return
        with self._lock:
            self._v, self._steer = float(msg.speed_mps), float(msg.steering_angle_rad)
            self._reverse = msg.gear == msg.GEAR_REVERSE
            self._state_ns = time.monotonic_ns()
            self.states += 1
        if self.on_new_state is not None:
            self.on_new_state()

    def _on_imu(self, msg, info: MessageInfo) -> None:
        wz = msg.angular_velocity.z
        if not math.isfinite(wz):
            return
        with self._lock:
            self._gyro_z = float(wz)
            self._imu_ns = time.monotonic_ns()
            self.imu_samples += 1

    @property
    def has_state(self) -> bool:
        with self._lock:
            return self.states > 0

    def step(self, dt_s: float, act: Actuation) -> None:
        target = actuation_to_drive(act, self.config)
        now = time.monotonic_ns()
        c = self.config
        with self._lock:
            if self.states and now - self._state_ns > self._stale_ns:
                self.stale_steps += 1
            self._hand_brake = act.hand_brake
            drive = act.throttle if not (act.brake > 0 or act.hand_brake) else 0.0
            self._current = c.IDLE_CURRENT_A + c.DRIVE_CURRENT_A * drive
            self._soc = max(0.0, self._soc - self._current * dt_s / (c.BATTERY_CAPACITY_AH * 3600.0))
            due = target != self._last or now - self._last_pub_ns >= self._republish_ns
            if due:
                self._last, self._last_pub_ns = target, now
        if due:
            self._publish(target)

    def _publish(self, t: DriveTarget) -> None:
        A = msgs.T("ackermann_msgs/msg/AckermannDrive")
        stamp = time.time_ns()
        self._pub.publish(msgs.T("ackermann_msgs/msg/AckermannDriveStamped")(
            header=msgs.header(stamp, "base_link"),
            drive=A(steering_angle=t.steer_rad, steering_angle_velocity=t.steer_rate_radps, speed=t.speed_mps,
                    acceleration=t.accel_mps2, jerk=-1.0 if t.reverse else 1.0)), stamp)
        self.published += 1

    def state(self) -> PlantState:
        c = self.config
        with self._lock:
            v, steer = self._v, self._steer
            gyro = self._imu_ns is not None and time.monotonic_ns() - self._imu_ns <= self._stale_ns
            omega = self._gyro_z if gyro else v * math.tan(steer) / c.WHEELBASE_M
            half = 0.5 * c.TRACK_M * omega
            volts = c.BATTERY_EMPTY_V + (c.BATTERY_FULL_V - c.BATTERY_EMPTY_V) * self._soc \
                - c.INTERNAL_RESISTANCE_OHM * self._current
            nan = float("nan")  # the pose is the twin's; it never goes on the bus
            return PlantState(nan, nan, nan, v, steer, self._reverse, omega, v - half, v + half, volts,
                              self._current, self._soc, self._hand_brake)
