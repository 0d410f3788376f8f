"""Reference planner: Hybrid A* with Reeds-Shepp analytic expansions (rsplan).

Plans a path for the car's rear-axle point (base_link) from a start pose to a goal pose in the
odom frame, forward and reverse, collision-checked against static obstacle boxes (the car's
covering circles must keep ``clearance_m`` from every box) and the lot walls (every footprint
corner at least ``wall_margin_m`` inside). Moving boxes (speed above ``static_speed_mps``) are
left to the MPC: planning around a walking pedestrian would only make the path wander.

The search expands arcs of length ``step_m`` at curvature ``{-1/R, 0, +1/R}`` in both
directions on an (x, y, yaw) grid, and from every popped node tries a Reeds-Shepp shot to the
goal that ends with a straight ``runway_m`` in ``final_direction`` (reverse parking: -1). The
result is resampled at ``spacing_m`` and split into segments at cusps.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import time

import numpy as np
import rsplan

from icoil.co.errors import PlanningError
from icoil.co.geometry import (DYNAMIC_KINDS, Footprint, LotBounds, Pose2D, boxes_to_rows,
                               footprint_clearance, wall_clearance)

__all__ = ["PlannerConfig", "PathSegment", "ReferencePath", "plan_path", "needs_replan",
           "path_is_free"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Hybrid A* settings (metres, radians)."""

    turn_radius_m: float = 0.70          # > L / tan(0.5) = 0.595 m, leaves the MPC some slack
    xy_res_m: float = 0.10
    yaw_bins: int = 72
    step_m: float = 0.20
    sample_m: float = 0.05
    clearance_m: float = 0.08            # circles vs boxes; MPC keeps d_safe (< this)
    wall_margin_m: float = 0.03
    reverse_cost: float = 1.5
    switch_cost_m: float = 0.5
    steer_cost_m: float = 0.02
    heuristic_weight: float = 1.5
    runway_m: float = 0.25
    final_direction: int = -1
    spacing_m: float = 0.05
    max_expansions: int = 6000
    max_time_s: float = 0.5   # a failing search must not stall the control loop
    static_speed_mps: float = 0.05
    stray_m: float = 0.25
    stray_yaw_rad: float = 0.6
    # from a start closer than clearance_m (or overlapping a box: a perception error), the
    # clearance the path needs grows from the start's to clearance_m over this path length
    overlap_escape_m: float = 0.3


@dataclasses.dataclass(frozen=True)
class PathSegment:
    """A piece of the path driven in one direction: arrays of x, y, yaw and arc length s (m)."""

    direction: int
    xy_yaw: np.ndarray      # (N, 3)
    s: np.ndarray           # (N,) arc length from the segment start

    @property
    def length_m(self) -> float:
        return float(self.s[-1])


@dataclasses.dataclass(frozen=True)
class ReferencePath:
    """The planned path, split at cusps; ``waypoints()`` gives rows (x, y, yaw, direction)."""

    segments: tuple[PathSegment, ...]
    plan_time_s: float = 0.0
    expansions: int = 0

    def waypoints(self) -> np.ndarray:
        rows = [np.column_stack([seg.xy_yaw, np.full(len(seg.s), seg.direction)])
                for seg in self.segments]
        return np.vstack(rows)

    @property
    def length_m(self) -> float:
        return sum(seg.length_m for seg in self.segments)


# DYNAMIC_KINDS (icoil.co.geometry): the planner leaves them to the MPC even while they stand
# still (a pedestrian waiting beside the car must not make the lot unplannable).


def _static_rows(boxes, cfg: PlannerConfig) -> np.ndarray:
    return boxes_to_rows([b for b in boxes
                          if b.speed_mps <= cfg.static_speed_mps and b.kind not in DYNAMIC_KINDS])


def _free(fp, rows, lot, cfg, x, y, yaw, clearance_m=None) -> np.ndarray:
    """Per pose: inside the walls by the margin and ``clearance_m`` (a number, or one per pose)
    from every box."""
    ok = wall_clearance(fp, x, y, yaw, lot) >= cfg.wall_margin_m
    if len(rows):
        ok &= footprint_clearance(fp, x, y, yaw, rows) >= (cfg.clearance_m if clearance_m is None else clearance_m)
    return ok


def path_is_free(path: np.ndarray, boxes, lot: LotBounds, fp: Footprint = Footprint(),
                 cfg: PlannerConfig = PlannerConfig(), clearance_m: float | None = None) -> bool:
    """True when every (x, y, yaw, ...) row of ``path`` is clear of the static boxes and walls."""
    c = cfg if clearance_m is None else dataclasses.replace(cfg, clearance_m=clearance_m)
    return bool(np.all(_free(fp, _static_rows(boxes, c), lot, c, path[:, 0], path[:, 1], path[:, 2])))


def _arc(x, y, yaw, direction, kappa, length, n):
    """Poses along an arc of signed curvature kappa (1/m), n samples, end included."""
    s = direction * np.linspace(length / n, length, n)
    if abs(kappa) < 1e-9:
        return x + s * math.cos(yaw), y + s * math.sin(yaw), np.full(n, yaw)
    th = yaw + kappa * s
    return (x + (np.sin(th) - math.sin(yaw)) / kappa,
            y - (np.cos(th) - math.cos(yaw)) / kappa, th)


def _rs_shot(pose, goal, cfg):
    try:
        p = rsplan.path(pose, (goal.x, goal.y, goal.yaw), cfg.turn_radius_m,
                        cfg.final_direction * cfg.runway_m, cfg.sample_m)
    except (ValueError, IndexError, ZeroDivisionError):
        return None
    wps = p.waypoints()
    return np.array([[w.x, w.y, w.yaw, w.driving_direction] for w in wps]), p.total_length


def plan_path(start: Pose2D, goal: Pose2D, boxes, lot: LotBounds,
              fp: Footprint = Footprint(), cfg: PlannerConfig = PlannerConfig()) -> ReferencePath:
    """Plan a collision-free forward/reverse path; raises :class:`PlanningError` if none.

    From a start closer than ``clearance_m`` to a box the path must first lead away: the
    clearance it needs ramps from the start's (an overlap too: a perception error, the car is
    not touching the box) up to the full clearance over ``overlap_escape_m`` of path, and
    its first motion goes the way a straight step gains clearance (the MPC does not find "turn
    the wheels first, then drive" there). When no such path exists (a pedestrian held where it
    stands beside the car) the old allowance is the fallback: the whole path may keep the
    start's clearance, never less (never less than 0, with the ramp out of an overlap)."""
    t0 = time.perf_counter()
    rows = _static_rows(boxes, cfg)
    c0 = math.inf
    if len(rows):
        c0 = float(np.min(footprint_clearance(fp, np.array([start.x]), np.array([start.y]),
                                              np.array([start.yaw]), rows)))
    if c0 >= cfg.clearance_m:
        return _search(start, goal, rows, lot, fp, cfg, lambda s_m: cfg.clearance_m, (1, -1), t0,
                       t0 + cfg.max_time_s)
    step = np.array([cfg.sample_m, -cfg.sample_m])
    cs = footprint_clearance(fp, start.x + step * math.cos(start.yaw), start.y + step * math.sin(start.yaw),
                             np.full(2, start.yaw), rows)
    away = (1,) if cs[0] > cs[1] else (-1,)

    def ramp(to: float):
        c_start = min(c0 - 0.002, to)
        return lambda s_m: np.minimum(to, c_start + (to - c_start) * s_m / cfg.overlap_escape_m)
    try:
        return _search(start, goal, rows, lot, fp, cfg, ramp(cfg.clearance_m), away, t0,
                       t0 + 0.5 * cfg.max_time_s)
    except PlanningError as exc:
        log.debug("no path leading out of the close start (%s); keeping its clearance", exc)
    clear = max(0.0, c0 - 0.005)
    return _search(start, goal, rows, lot, fp, cfg, ramp(clear) if c0 < 0.0 else (lambda s_m: clear),
                   away if c0 < 0.0 else (1, -1), t0, t0 + cfg.max_time_s)


def _search(start: Pose2D, goal: Pose2D, rows: np.ndarray, lot: LotBounds, fp: Footprint,
            cfg: PlannerConfig, need, first_dirs: tuple[int, ...], t0: float, deadline: float) -> ReferencePath:
    """Hybrid A* with Reeds-Shepp shots; ``need(s_m)`` is the clearance a sample must keep at
    path length ``s_m`` from the start, ``first_dirs`` the directions allowed out of it."""
    n_sub = max(1, int(round(cfg.step_m / cfg.sample_m)))
    kappas = (1.0 / cfg.turn_radius_m, 0.0, -1.0 / cfg.turn_radius_m)
    yaw_res = 2 * math.pi / cfg.yaw_bins

    def key(x, y, yaw):
        return (int(math.floor(x / cfg.xy_res_m)), int(math.floor(y / cfg.xy_res_m)),
                int(round(yaw / yaw_res)) % cfg.yaw_bins)

    def h(x, y, yaw):
        dyaw = abs(math.atan2(math.sin(goal.yaw - yaw), math.cos(goal.yaw - yaw)))
        return cfg.heuristic_weight * max(math.hypot(goal.x - x, goal.y - y),
                                          dyaw * cfg.turn_radius_m)

    # node: (x, y, yaw, direction, g, parent index, samples (n,4), path length from the start)
    nodes = [(start.x, start.y, start.yaw, 0, 0.0, -1, np.zeros((0, 4)), 0.0)]
    heap = [(h(start.x, start.y, start.yaw), 0)]
    closed: set = set()
    expansions = 0
    while heap and expansions < cfg.max_expansions and (expansions % 50 or time.perf_counter() < deadline):
        _, idx = heapq.heappop(heap)
        x, y, yaw, d0, g, _, _, s0 = nodes[idx]
        k = key(x, y, yaw)
        if k in closed:
            continue
        closed.add(k)
        expansions += 1
        shot = _rs_shot((x, y, yaw), goal, cfg)
        if shot is not None and idx == 0 and len(shot[0]) > 1 and int(shot[0][1, 3]) not in first_dirs:
            shot = None
        if shot is not None and np.all(_free(fp, rows, lot, cfg, shot[0][:, 0], shot[0][:, 1],
                                             shot[0][:, 2], need(s0 + cfg.sample_m * np.arange(len(shot[0]))))):
            chain = [shot[0]]
            while idx >= 0:
                chain.append(nodes[idx][6])
                idx = nodes[idx][5]
            raw = np.vstack([np.array([[start.x, start.y, start.yaw, 0.0]])] + chain[::-1])
            path = _build_path(raw, cfg, time.perf_counter() - t0, expansions)
            log.debug("planned %.2f m in %.1f ms, %d expansions", path.length_m,
                      1e3 * path.plan_time_s, expansions)
            return path
        cand = []
        for direction in (first_dirs if idx == 0 else (1, -1)):
            for kappa in kappas:
                xs, ys, ths = _arc(x, y, yaw, direction, kappa, cfg.step_m, n_sub)
                cand.append((direction, kappa, xs, ys, ths))
        xs = np.concatenate([c[2] for c in cand])
        ys = np.concatenate([c[3] for c in cand])
        ths = np.concatenate([c[4] for c in cand])
        s_sub = s0 + cfg.step_m * np.arange(1, n_sub + 1) / n_sub
        ok = _free(fp, rows, lot, cfg, xs, ys, ths, need(np.tile(s_sub, len(cand)))).reshape(len(cand), n_sub).all(axis=1)
        for (direction, kappa, xs_, ys_, ths_), good in zip(cand, ok):
            if not good:
                continue
            nx, ny, nth = float(xs_[-1]), float(ys_[-1]), float(ths_[-1])
            if key(nx, ny, nth) in closed:
                continue
            cost = cfg.step_m * (cfg.reverse_cost if direction < 0 else 1.0)
            cost += cfg.steer_cost_m * (kappa != 0.0)
            cost += cfg.switch_cost_m * (d0 != 0 and direction != d0)
            samples = np.column_stack([xs_, ys_, ths_, np.full(n_sub, direction)])
            nodes.append((nx, ny, nth, direction, g + cost, idx, samples, s0 + cfg.step_m))
            heapq.heappush(heap, (g + cost + h(nx, ny, nth), len(nodes) - 1))
    raise PlanningError(f"no path from {start} to {goal} after {expansions} expansions "
                        f"({1e3 * (time.perf_counter() - t0):.0f} ms)")


def _build_path(raw: np.ndarray, cfg: PlannerConfig, plan_s: float, expansions: int) -> ReferencePath:
    """Split raw (x, y, yaw, dir) samples at direction changes and resample each piece."""
    raw = raw.copy()
    raw[0, 3] = raw[1, 3] if len(raw) > 1 else 1.0
    raw[:, 2] = np.unwrap(raw[:, 2])
    segments: list[PathSegment] = []
    start = 0
    for i in range(1, len(raw) + 1):
        if i == len(raw) or raw[i, 3] != raw[start + 1 if start + 1 < len(raw) else start, 3]:
            piece = raw[start:i]               # a cusp point ends one piece and starts the next
            if len(piece) >= 2:
                seg = _resample(piece, cfg.spacing_m)
                if seg.length_m > 1e-3:
                    segments.append(seg)
            start = i - 1
    return ReferencePath(segments=tuple(segments), plan_time_s=plan_s, expansions=expansions)


def _resample(piece: np.ndarray, spacing: float) -> PathSegment:
    d = np.hypot(np.diff(piece[:, 0]), np.diff(piece[:, 1]))
    keep = np.concatenate([[True], d > 1e-9])
    piece, s = piece[keep], np.concatenate([[0.0], np.cumsum(d[d > 1e-9])])
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    si = np.linspace(0.0, s[-1], n)
    xyz = np.column_stack([np.interp(si, s, piece[:, j]) for j in range(3)])
    direction = int(np.sign(piece[-1, 3])) or 1
    return PathSegment(direction=direction, xy_yaw=xyz, s=si)


def needs_replan(pose: Pose2D, path: ReferencePath, boxes, lot: LotBounds, segment_index: int = 0,
                 fp: Footprint = Footprint(), cfg: PlannerConfig = PlannerConfig()) -> str | None:
    """Why the rest of ``path`` (from ``segment_index``) is no longer good, or None.

    "blocked": a static box now overlaps the remaining path (clearance below half the
    planner's); "strayed": the car is more than ``stray_m`` from the current segment or its
    heading is off by more than ``stray_yaw_rad``.
    """
    if segment_index >= len(path.segments):
        return None
    seg = path.segments[segment_index]
    dist = np.hypot(seg.xy_yaw[:, 0] - pose.x, seg.xy_yaw[:, 1] - pose.y)
    i = int(np.argmin(dist))
    dyaw = math.atan2(math.sin(seg.xy_yaw[i, 2] - pose.yaw), math.cos(seg.xy_yaw[i, 2] - pose.yaw))
    if dist[i] > cfg.stray_m or abs(dyaw) > cfg.stray_yaw_rad:
        return "strayed"
    rest = np.vstack([seg.xy_yaw[i:]] + [s.xy_yaw for s in path.segments[segment_index + 1:]])
    if not path_is_free(rest, boxes, lot, fp, cfg, clearance_m=0.5 * cfg.clearance_m):
        return "blocked"
    return None
