"""Obstacles: parked cars (static boxes) and pedestrians (kinematic cylinders on paths).

Specs are plain frozen data (part of a :class:`twin.scenarios.Scenario`); bodies are made in a
PyBullet client. Pedestrians are static (mass 0) bodies whose pose the sim resets every physics
substep from :class:`PedestrianWalker`, a pure arc-length walker that goes back and forth
along its path and (optionally) stands still while its next position would touch the ego car.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as pb

__all__ = ["ObjectState", "ParkedCarSpec", "PedestrianSpec", "ObstacleSpec", "PedestrianWalker", "spawn_parked_car",
           "spawn_pedestrian", "PARKED_CAR", "PEDESTRIAN", "WALL"]

PARKED_CAR = "parked_car"
PEDESTRIAN = "pedestrian"
WALL = "wall"


@dataclass(frozen=True, kw_only=True)
class ParkedCarSpec:
    """A parked car box: centre (m) and yaw (rad) in the world, size (m), its slot."""

    obstacle_id: int
    slot: int
    x_m: float
    y_m: float
    yaw_rad: float
    length_m: float
    width_m: float
    height_m: float
    kind: str = PARKED_CAR


@dataclass(frozen=True, kw_only=True)
class PedestrianSpec:
    """A pedestrian cylinder walking back and forth along ``path`` (world points, m) at
    ``speed_mps``, starting ``start_s_m`` along the out-and-back loop (0 <= s < 2 * length)."""

    obstacle_id: int
    path: tuple[tuple[float, float], ...]
    speed_mps: float
    start_s_m: float
    radius_m: float
    height_m: float
    kind: str = PEDESTRIAN

    @property
    def path_length_m(self) -> float:
        return sum(math.dist(a, b) for a, b in zip(self.path, self.path[1:]))


ObstacleSpec = ParkedCarSpec | PedestrianSpec


def _point_at(path: tuple[tuple[float, float], ...], d: float) -> tuple[float, float, float, float]:
    """Point at distance d along the polyline and its unit direction."""
    for a, b in zip(path, path[1:]):
        seg = math.dist(a, b)
        if d <= seg or b is path[-1]:
            t = min(max(d / seg, 0.0), 1.0) if seg > 0 else 0.0
            ux, uy = ((b[0] - a[0]) / seg, (b[1] - a[1]) / seg) if seg > 0 else (0.0, 0.0)
            return a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), ux, uy
        d -= seg
    raise AssertionError("unreachable")


class PedestrianWalker:
    """Arc-length state of one pedestrian; ``s`` runs over the out-and-back loop."""

    def __init__(self, spec: PedestrianSpec) -> None:
        self.spec = spec
        self.loop_m = 2.0 * spec.path_length_m
        self.s_m = spec.start_s_m % self.loop_m if self.loop_m > 0 else 0.0
        self.moving = True
        self.blocked_s = 0.0

    def pose_at(self, s_m: float) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) at loop position s (velocity at the nominal speed)."""
        length = self.spec.path_length_m
        s = s_m % self.loop_m if self.loop_m > 0 else 0.0
        if s <= length:
            x, y, ux, uy = _point_at(self.spec.path, s)
        else:
            x, y, ux, uy = _point_at(self.spec.path, 2.0 * length - s)
            ux, uy = -ux, -uy
        return x, y, ux * self.spec.speed_mps, uy * self.spec.speed_mps

    def current(self) -> tuple[float, float, float, float]:
        x, y, vx, vy = self.pose_at(self.s_m)
        return (x, y, vx, vy) if self.moving else (x, y, 0.0, 0.0)

    def next_position(self, dt_s: float) -> tuple[float, float]:
        x, y, _, _ = self.pose_at(self.s_m + self.spec.speed_mps * dt_s)
        return x, y

    def advance(self, dt_s: float, blocked: bool = False, turn_back_after_s: float = 0.0) -> None:
        """Walk for dt_s unless ``blocked`` (then stand still). Blocked for longer than
        ``turn_back_after_s`` (> 0), the pedestrian turns round and walks back the way it came,
        as people do when a car waits for them: otherwise the two would wait for each other."""
        self.moving = not blocked
        if blocked:
            self.blocked_s = getattr(self, "blocked_s", 0.0) + dt_s
            if turn_back_after_s > 0 and self.blocked_s >= turn_back_after_s and self.loop_m > 0:
                self.s_m = (self.loop_m - self.s_m) % self.loop_m  # same place, opposite heading
                self.blocked_s = 0.0
            return
        self.blocked_s = 0.0
        if self.loop_m > 0:
            self.s_m = (self.s_m + self.spec.speed_mps * dt_s) % self.loop_m


def spawn_parked_car(cid: int, spec: ParkedCarSpec, rgba) -> int:
    half = (spec.length_m / 2, spec.width_m / 2, spec.height_m / 2)
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
    return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                              basePosition=(spec.x_m, spec.y_m, spec.height_m / 2),
                              baseOrientation=pb.getQuaternionFromEuler((0, 0, spec.yaw_rad)),
                              physicsClientId=cid)


def spawn_pedestrian(cid: int, spec: PedestrianSpec, rgba, x_m: float, y_m: float) -> int:
    col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=spec.radius_m, height=spec.height_m, physicsClientId=cid)
    vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=spec.radius_m, length=spec.height_m, rgbaColor=rgba,
                               physicsClientId=cid)
    return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                              basePosition=(x_m, y_m, spec.height_m / 2), physicsClientId=cid)


@dataclass(frozen=True, kw_only=True)
class ObjectState:
    """Ground truth (or a noisy detection) of one object, world frame: box centre (m), yaw
    (rad), footprint length along yaw / width / height (m), velocity (m/s)."""

    object_id: int
    kind: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    length_m: float
    width_m: float
    height_m: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
