"""The parking lot: pure geometry (slots, goal pose, walls, lines) and its PyBullet bodies.

World frame: x east, y north, z up, metres. The slot row lies along the south side; the lane
(aisle) is north of it. See docs/twin.md for the drawing.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import pybullet as pb

from twin.config import LotConfig, VehicleConfig

__all__ = ["SlotRect", "BoxGeom", "LotBodies", "slot_rect", "goal_pose", "wall_boxes", "line_boxes", "build_lot"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SlotRect:
    """A parking slot's rectangle between the centres of its lines (m, world frame)."""

    index: int
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    @property
    def centre_x_m(self) -> float:
        return 0.5 * (self.x_min_m + self.x_max_m)


@dataclass(frozen=True, kw_only=True)
class BoxGeom:
    """An axis-aligned box: centre (m) and half extents (m), world frame."""

    name: str
    centre_m: tuple[float, float, float]
    half_extents_m: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class LotBodies:
    """PyBullet body ids of the lot."""

    floor: int
    walls: tuple[int, ...]
    wall_geoms: tuple[BoxGeom, ...]
    lines: int
    goal_mark: int | None


def slot_rect(lot: LotConfig, index: int) -> SlotRect:
    """Slot ``index`` (0 = westmost)."""
    if not 0 <= index < lot.n_slots:
        raise ValueError(f"slot index {index} outside 0..{lot.n_slots - 1}")
    x0 = lot.slot_x0_m + index * lot.slot_width_m
    return SlotRect(index=index, x_min_m=x0, x_max_m=x0 + lot.slot_width_m,
                    y_min_m=lot.slot_y_min_m, y_max_m=lot.slot_y_min_m + lot.slot_depth_m)


def goal_pose(lot: LotConfig, vehicle: VehicleConfig, index: int | None = None) -> tuple[float, float, float]:
    """The reverse-parked goal pose (x m, y m, yaw rad) of base_link in slot ``index``:
    facing north (nose out), centred laterally, rear bumper ``goal_rear_gap_m`` from the back."""
    slot = slot_rect(lot, lot.goal_slot if index is None else index)
    y = slot.y_min_m + lot.goal_rear_gap_m - vehicle.footprint_x_min_m
    return (slot.centre_x_m, y, math.pi / 2)


def wall_boxes(lot: LotConfig) -> tuple[BoxGeom, ...]:
    """The four curbs: inner faces at the floor limits, ``wall_thickness_m`` thick."""
    t, h = lot.wall_thickness_m, lot.wall_height_m
    x0, x1, y0, y1 = lot.floor_x_min_m, lot.floor_x_max_m, lot.floor_y_min_m, lot.floor_y_max_m
    half_len_x = 0.5 * (x1 - x0) + t
    half_len_y = 0.5 * (y1 - y0)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return (
        BoxGeom(name="wall_south", centre_m=(cx, y0 - t / 2, h / 2), half_extents_m=(half_len_x, t / 2, h / 2)),
        BoxGeom(name="wall_north", centre_m=(cx, y1 + t / 2, h / 2), half_extents_m=(half_len_x, t / 2, h / 2)),
        BoxGeom(name="wall_west", centre_m=(x0 - t / 2, cy, h / 2), half_extents_m=(t / 2, half_len_y, h / 2)),
        BoxGeom(name="wall_east", centre_m=(x1 + t / 2, cy, h / 2), half_extents_m=(t / 2, half_len_y, h / 2)),
    )


def line_boxes(lot: LotConfig) -> tuple[BoxGeom, ...]:
    """Painted slot separator lines (visual only), centred on the slot boundaries x_i."""
    hw, hh = lot.line_width_m / 2, lot.line_height_m / 2
    y0, y1 = lot.slot_y_min_m, lot.slot_y_min_m + lot.slot_depth_m
    out = []
    for i in range(lot.n_slots + 1):
        x = lot.slot_x0_m + i * lot.slot_width_m
        out.append(BoxGeom(name=f"line_{i}", centre_m=(x, 0.5 * (y0 + y1), hh + 0.001),
                           half_extents_m=(hw, 0.5 * (y1 - y0), hh)))
    return tuple(out)


def _static_box(cid: int, geom: BoxGeom, rgba, collide: bool) -> int:
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=geom.half_extents_m, rgbaColor=rgba, physicsClientId=cid)
    col = (pb.createCollisionShape(pb.GEOM_BOX, halfExtents=geom.half_extents_m, physicsClientId=cid)
           if collide else -1)
    return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                              basePosition=geom.centre_m, physicsClientId=cid)


def build_lot(cid: int, lot: LotConfig, goal_index: int | None = None) -> LotBodies:
    """Create floor, curbs, painted lines and (optionally) the goal-slot floor mark."""
    margin = 1.0
    fx0, fx1 = lot.floor_x_min_m - margin, lot.floor_x_max_m + margin
    fy0, fy1 = lot.floor_y_min_m - margin, lot.floor_y_max_m + margin
    floor_half = (0.5 * (fx1 - fx0), 0.5 * (fy1 - fy0), 0.005)
    floor_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=floor_half, rgbaColor=lot.floor_rgba,
                                     visualFramePosition=(0, 0, -0.005), physicsClientId=cid)
    floor_col = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
    floor = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=floor_col, baseVisualShapeIndex=floor_vis,
                               basePosition=(0.5 * (fx0 + fx1), 0.5 * (fy0 + fy1), 0.0), physicsClientId=cid)
    geoms = wall_boxes(lot)
    walls = tuple(_static_box(cid, g, lot.wall_rgba, collide=True) for g in geoms)
    lines_geom = line_boxes(lot)
    lines_vis = pb.createVisualShapeArray(
        shapeTypes=[pb.GEOM_BOX] * len(lines_geom),
        halfExtents=[g.half_extents_m for g in lines_geom],
        visualFramePositions=[g.centre_m for g in lines_geom],
        physicsClientId=cid,
    )
    lines = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=lines_vis,
                               physicsClientId=cid)
    pb.changeVisualShape(lines, -1, rgbaColor=lot.line_rgba, physicsClientId=cid)
    goal_mark = None
    if lot.mark_goal_slot:
        s = slot_rect(lot, lot.goal_slot if goal_index is None else goal_index)
        inset = lot.line_width_m
        g = BoxGeom(name="goal_mark", centre_m=(s.centre_x_m, 0.5 * (s.y_min_m + s.y_max_m), 0.0005),
                    half_extents_m=(0.5 * (s.x_max_m - s.x_min_m) - inset, 0.5 * (s.y_max_m - s.y_min_m) - inset / 2,
                                    0.0005))
        goal_mark = _static_box(cid, g, lot.goal_rgba, collide=False)
    log.debug("lot built: floor %d walls %s lines %d goal %s", floor, walls, lines, goal_mark)
    return LotBodies(floor=floor, walls=walls, wall_geoms=geoms, lines=lines, goal_mark=goal_mark)
