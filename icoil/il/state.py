"""What IL is told besides the BEV image: where the slot is, how fast the car goes, which gear.

The paper's network sees one BEV frame only. That frame cannot tell a cusp (the car stopped,
about to reverse) from the first reverse frames, and from a remote start the slot is outside
the 4 m BEV altogether. A driver knows both: the gear they are in and where they mean to park.
:func:`il_state` gives the network exactly that, from inputs the controller already has on the
key space (the odometry and the parking task) and the command it last sent:

====  ===============  ===================================================================
 #    name             meaning
====  ===============  ===================================================================
 0    goal_x_m         the goal pose's position in the ego (base_link) frame, forward
 1    goal_y_m         ... to the left
 2    goal_cos_yaw     cos of the goal's heading relative to the ego heading
 3    goal_sin_yaw     sin of it
 4    speed_mps        the odometry's signed forward speed
 5    gear             +1 if the last moving command sent was forward, -1 reverse
====  ===============  ===================================================================

Pure: numbers in, a float32 vector out. The training data (``icoil collect``) computes it
from the twin's ego state and the gear of the command driven; the controller (``icoil drive``,
``icoil resim``) from the frame's odometry, its task and the gear of the command sent
(:class:`GearMemory`). The network normalises it (its checkpoint holds the scale).
"""

from __future__ import annotations

import math

import numpy as np

from icoil.il.actions import ActionTable

__all__ = ["STATE_FEATURES", "STATE_DIM", "il_state", "GearMemory"]

STATE_FEATURES = ("goal_x_m", "goal_y_m", "goal_cos_yaw", "goal_sin_yaw", "speed_mps", "gear")
STATE_DIM = len(STATE_FEATURES)


def il_state(ego_x_m: float, ego_y_m: float, ego_yaw_rad: float, speed_mps: float,
             goal_x_m: float, goal_y_m: float, goal_yaw_rad: float, gear: int) -> np.ndarray:
    """The state vector (float32, :data:`STATE_DIM`) of one frame; ValueError on a non-finite input."""
    vals = (ego_x_m, ego_y_m, ego_yaw_rad, speed_mps, goal_x_m, goal_y_m, goal_yaw_rad)
    if not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"IL state from non-finite input {vals}")
    if gear not in (1, -1):
        raise ValueError(f"gear must be +1 or -1, got {gear!r}")
    dx, dy = goal_x_m - ego_x_m, goal_y_m - ego_y_m
    c, s = math.cos(ego_yaw_rad), math.sin(ego_yaw_rad)
    dyaw = goal_yaw_rad - ego_yaw_rad
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.cos(dyaw), math.sin(dyaw), speed_mps, gear],
                    dtype=np.float32)


class GearMemory:
    """The gear of the last moving command sent (+1 forward, -1 reverse; forward at a reset).

    A brake or stop command keeps the gear: at a cusp the car stands in the gear it arrived in
    until a command moves it the other way. A command moves when the action table says it means
    to (:meth:`~icoil.il.actions.ActionTable.intends_motion`: the rule the expert's labels follow).
    """

    def __init__(self, table: ActionTable | None = None) -> None:
        self.table = table or ActionTable()
        self.gear = 1

    def reset(self) -> None:
        self.gear = 1

    def sent(self, throttle: float, brake: float, reverse: bool, hand_brake: bool = False) -> int:
        """Tell it a command went out; returns the gear after it."""
        if self.table.intends_motion(throttle, brake, hand_brake):
            self.gear = -1 if reverse else 1
        return self.gear
