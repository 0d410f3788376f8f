"""The shared 1:10 parking lot as CO data (a copy of the shared conventions, not the twin's code).

Slot i spans x in [-2.5 + 0.5 i, -2.0 + 0.5 i], y in [-0.8, -0.05]. The reverse-parked goal
faces north with the rear bumper ``rear_gap_m`` from the back curb.
"""

from __future__ import annotations

import math

from icoil.co.geometry import Box, Footprint, LotBounds, Pose2D

__all__ = ["LOT", "slot_centre_x", "slot_goal", "parked_car"]

LOT = LotBounds(x_min=-2.5, x_max=2.5, y_min=-0.8, y_max=1.8)
SLOT_WIDTH_M = 0.5
SLOT_Y_M = (-0.8, -0.05)


def slot_centre_x(index: int) -> float:
    return -2.5 + SLOT_WIDTH_M * index + 0.5 * SLOT_WIDTH_M


def slot_goal(index: int = 5, fp: Footprint = Footprint(), rear_gap_m: float = 0.08) -> Pose2D:
    """base_link goal pose for reverse parking in slot ``index`` (facing north)."""
    return Pose2D(x=slot_centre_x(index), y=SLOT_Y_M[0] + rear_gap_m + fp.REAR_OVERHANG_M,
                  yaw=math.pi / 2)


def parked_car(index: int, ident: int = 0, length_m: float = 0.46, width_m: float = 0.29) -> Box:
    """A parked car centred in slot ``index``, nose north, rear 0.08 m from the curb."""
    y = SLOT_Y_M[0] + 0.08 + 0.5 * length_m
    return Box(x=slot_centre_x(index), y=y, yaw=math.pi / 2, length_m=length_m, width_m=width_m,
               kind="car", id=ident)
