"""Low-level map: the MPC's desired speed and steering angle -> the command vector.

It inverts the shared powertrain model of the scale car (the twin implements it):

* ``v_cmd = throttle * MAX_SPEED_MPS`` with the sign of the gear (``reverse``); the speed
  follows ``v_cmd`` at up to 1.5 m/s^2. So ``throttle = |v_des| / MAX_SPEED_MPS``, clipped to
  [0, 1], where ``v_des`` is the speed the MPC wants one control period ahead.
* brake ``b`` decelerates at ``b * 3.0`` m/s^2 and overrides throttle. A stop (``|v_des|``
  below ``stop_speed_mps``) is braked with ``b = |v| / (3.0 * dt)`` (enough to stop within one
  control period), at least ``hold_brake`` once stopped, so the car holds still.
* the gear follows ``reverse`` only below 0.05 m/s; when the wanted direction differs from
  the current motion, command full brake (no throttle) until the car is slow enough.
* steering: CARLA sign, ``steer = -delta / MAX_STEER_RAD`` (steer > 0 turns right).
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["Command", "LowLevelConfig", "to_command", "BRAKE", "HOLD"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Command:
    """The paper's action vector, fields as carla_msgs/msg/CarlaEgoVehicleControl."""

    throttle: float = 0.0
    steer: float = 0.0
    brake: float = 0.0
    hand_brake: bool = False
    reverse: bool = False


BRAKE = Command(throttle=0.0, steer=0.0, brake=1.0)
HOLD = Command(throttle=0.0, steer=0.0, brake=1.0, hand_brake=True)


@dataclasses.dataclass(frozen=True, kw_only=True)
class LowLevelConfig:
    """Powertrain constants of the shared conventions (SI units)."""

    MAX_SPEED_MPS: float = 1.0
    MAX_STEER_RAD: float = 0.5
    BRAKE_DECEL_MPS2: float = 3.0
    GEAR_SWITCH_SPEED_MPS: float = 0.05
    control_dt_s: float = 0.05
    stop_speed_mps: float = 0.01
    hold_brake: float = 0.3


def to_command(v_des_mps: float, delta_des_rad: float, v_now_mps: float,
               cfg: LowLevelConfig = LowLevelConfig(), keep_steer: bool = True) -> Command:
    """Command that makes the powertrain reach ``v_des`` (m/s, signed) and ``delta_des`` (rad).

    ``v_now`` is the measured signed speed. Non-finite inputs give full brake, steer 0.
    """
    if not all(math.isfinite(v) for v in (v_des_mps, delta_des_rad, v_now_mps)):
        return BRAKE
    steer = max(-1.0, min(1.0, -delta_des_rad / cfg.MAX_STEER_RAD))
    if not keep_steer:
        steer = 0.0
    want_rev = v_des_mps < 0.0
    moving_fwd = v_now_mps > cfg.GEAR_SWITCH_SPEED_MPS
    moving_rev = v_now_mps < -cfg.GEAR_SWITCH_SPEED_MPS
    if abs(v_des_mps) < cfg.stop_speed_mps:
        b = abs(v_now_mps) / (cfg.BRAKE_DECEL_MPS2 * cfg.control_dt_s)
        return Command(throttle=0.0, steer=steer, brake=min(1.0, max(cfg.hold_brake, b)),
                       reverse=v_now_mps < 0.0)
    if (want_rev and moving_fwd) or (not want_rev and moving_rev):
        return Command(throttle=0.0, steer=steer, brake=1.0, reverse=not want_rev)
    throttle = min(1.0, abs(v_des_mps) / cfg.MAX_SPEED_MPS)
    return Command(throttle=throttle, steer=steer, brake=0.0, reverse=want_rev)
