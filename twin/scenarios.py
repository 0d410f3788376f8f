"""Scenarios from a seed: the paper's levels and the sensitivity family (its Fig. 8).

- ``easy``: 3 parked cars: the goal slot's two neighbours and one other slot drawn by seed.
- ``normal``: easy + 2 pedestrians crossing the lane (along y, back and forth).
- ``hard``: normal + image and box noise (twin/noise.py).
- ``sensitivity``: ``n_obstacles`` parked cars (neighbours first, then random slots) and
  ``n_moving`` pedestrians (default 0).

Every draw comes from ``numpy.random.default_rng([seed, stream])`` with one stream per
purpose (start, parked cars, pedestrians), so the same seed gives the same scenario and
changing the obstacle count leaves the start pose as it was.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from twin.config import TwinConfig
from twin.errors import ScenarioError
from twin.geometry import point_box_distance
from twin.lot import goal_pose, slot_rect
from twin.obstacles import ObstacleSpec, ParkedCarSpec, PedestrianSpec, PedestrianWalker

__all__ = ["Scenario", "make_scenario", "LEVELS", "STARTS"]

log = logging.getLogger(__name__)

LEVELS = ("easy", "normal", "hard", "sensitivity")
STARTS = ("close", "remote", "random")
_STREAM_START, _STREAM_STATIC, _STREAM_MOVING = 0, 1, 2


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One episode's set-up. Poses are (x m, y m, yaw rad) of base_link in the world frame."""

    level: str
    seed: int
    start_kind: str
    start_pose: tuple[float, float, float]
    goal_slot: int
    goal_pose: tuple[float, float, float]
    obstacles: tuple[ObstacleSpec, ...]
    image_noise: bool = False
    box_noise: bool = False

    @property
    def n_static(self) -> int:
        return sum(isinstance(o, ParkedCarSpec) for o in self.obstacles)

    @property
    def n_moving(self) -> int:
        return sum(isinstance(o, PedestrianSpec) for o in self.obstacles)


def _start_pose(rng: np.random.Generator, cfg: TwinConfig, kind: str) -> tuple[float, float, float]:
    lot = cfg.lot
    lo, hi = {"close": (lot.close_x_min_m, lot.close_x_max_m), "remote": (lot.remote_x_min_m, lot.remote_x_max_m),
              "random": (lot.spawn_x_min_m, lot.spawn_x_max_m)}[kind]
    x = float(rng.uniform(lo, hi))
    y = float(rng.uniform(lot.spawn_y_min_m, lot.spawn_y_max_m))
    yaw = float(rng.uniform(-lot.spawn_yaw_max_rad, lot.spawn_yaw_max_rad))
    return x, y, yaw


def _parked_cars(rng: np.random.Generator, cfg: TwinConfig, goal: int, n: int) -> list[ParkedCarSpec]:
    lot, sc = cfg.lot, cfg.scenario
    neighbours = [s for s in (goal - 1, goal + 1) if 0 <= s < lot.n_slots]
    others = [s for s in range(lot.n_slots) if s != goal and s not in neighbours]
    order = neighbours + [int(s) for s in rng.permutation(others)]
    if n > len(order):
        raise ScenarioError(f"{n} parked cars asked for, only {len(order)} free slots")
    out = []
    for k, slot in enumerate(order[:n]):
        r = slot_rect(lot, slot)
        yaw = math.pi / 2 if rng.random() < 0.5 else -math.pi / 2
        jitter = float(rng.uniform(-sc.parked_lateral_jitter_m, sc.parked_lateral_jitter_m))
        out.append(ParkedCarSpec(
            obstacle_id=k + 1, slot=slot, x_m=r.centre_x_m + jitter,
            y_m=r.y_min_m + lot.goal_rear_gap_m + sc.parked_length_m / 2, yaw_rad=yaw,
            length_m=sc.parked_length_m, width_m=sc.parked_width_m, height_m=sc.parked_height_m))
    return out


def _pedestrians(rng: np.random.Generator, cfg: TwinConfig, goal: int, n: int, first_id: int,
                 start: tuple[float, float, float]) -> list[PedestrianSpec]:
    sc, veh = cfg.scenario, cfg.vehicle
    g = slot_rect(cfg.lot, goal)
    keep_out = (g.x_min_m - sc.pedestrian_goal_margin_m - sc.pedestrian_radius_m,
                g.x_max_m + sc.pedestrian_goal_margin_m + sc.pedestrian_radius_m)
    out: list[PedestrianSpec] = []
    for k in range(n):
        for _ in range(1000):
            x = float(rng.uniform(sc.pedestrian_x_min_m, sc.pedestrian_x_max_m))
            speed = float(rng.uniform(sc.pedestrian_speed_min_mps, sc.pedestrian_speed_max_mps))
            loop = 2.0 * (sc.pedestrian_y_max_m - sc.pedestrian_y_min_m)
            s0 = float(rng.uniform(0.0, loop))
            if keep_out[0] < x < keep_out[1]:
                continue
            if any(abs(x - o.path[0][0]) < sc.pedestrian_min_separation_m for o in out):
                continue
            spec = PedestrianSpec(obstacle_id=first_id + k,
                                  path=((x, sc.pedestrian_y_min_m), (x, sc.pedestrian_y_max_m)),
                                  speed_mps=speed, start_s_m=s0, radius_m=sc.pedestrian_radius_m,
                                  height_m=sc.pedestrian_height_m)
            px, py, _, _ = PedestrianWalker(spec).current()
            d = point_box_distance(px, py, *start, veh.footprint_x_min_m, veh.footprint_x_max_m,
                                   veh.footprint_half_width_m)
            if d - sc.pedestrian_radius_m < sc.pedestrian_start_clearance_m:
                continue
            out.append(spec)
            break
        else:
            raise ScenarioError(f"could not place pedestrian {k} clear of the start and the others")
    return out


def make_scenario(level: str, seed: int, *, start: str = "random", n_obstacles: int | None = None,
                  n_moving: int | None = None, goal_slot: int | None = None,
                  config: TwinConfig | None = None) -> Scenario:
    """Make the scenario of ``level`` from ``seed`` (a non-negative int).

    ``n_obstacles`` (parked cars) and ``n_moving`` (pedestrians) are for the ``sensitivity``
    level only; ``start`` is "close", "remote" or "random" (whole spawn region) at every level.
    """
    cfg = config or TwinConfig()
    sc = cfg.scenario
    if level not in LEVELS:
        raise ScenarioError(f"unknown level {level!r}; expected one of {LEVELS}")
    if start not in STARTS:
        raise ScenarioError(f"unknown start {start!r}; expected one of {STARTS}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative int, got {seed!r}")
    seed = int(seed)
    if level == "sensitivity":
        n_static = 0 if n_obstacles is None else int(n_obstacles)
        n_mov = 0 if n_moving is None else int(n_moving)
    else:
        if n_obstacles is not None or n_moving is not None:
            raise ScenarioError("n_obstacles / n_moving apply to the 'sensitivity' level only")
        n_static = sc.n_static_easy
        n_mov = 0 if level == "easy" else sc.n_moving_normal
    if n_static < 0 or not 0 <= n_mov <= sc.max_moving:
        raise ScenarioError(f"bad obstacle counts: {n_static} parked, {n_mov} moving (max {sc.max_moving})")
    goal = cfg.lot.goal_slot if goal_slot is None else int(goal_slot)
    if not 0 <= goal < cfg.lot.n_slots:
        raise ScenarioError(f"goal slot {goal} outside 0..{cfg.lot.n_slots - 1}")
    start_pose = _start_pose(np.random.default_rng([seed, _STREAM_START]), cfg, start)
    parked = _parked_cars(np.random.default_rng([seed, _STREAM_STATIC]), cfg, goal, n_static)
    peds = _pedestrians(np.random.default_rng([seed, _STREAM_MOVING]), cfg, goal, n_mov, len(parked) + 1,
                        start_pose)
    noisy = level == "hard"
    scenario = Scenario(level=level, seed=seed, start_kind=start, start_pose=start_pose, goal_slot=goal,
                        goal_pose=goal_pose(cfg.lot, cfg.vehicle, goal), obstacles=tuple(parked + peds),
                        image_noise=noisy, box_noise=noisy)
    log.debug("scenario %s seed %d: %d parked, %d moving", level, seed, len(parked), len(peds))
    return scenario
