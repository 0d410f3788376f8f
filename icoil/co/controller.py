"""COController: the pure CO core (plan, follow the segments through cusps, MPC, low-level map).

``step(now_ns, ego, boxes, task) -> (Command, COStatus)``; no sockets, no clocks of its own.
``ego`` = (x, y, yaw, v, delta or None) of base_link in odom (m, rad, m/s); ``boxes`` a list of
:class:`~icoil.co.geometry.Box`; ``task`` a :class:`ParkingTask`. Every failure path returns a
braking command; nothing here raises on bad data in the loop.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math

import numpy as np

from icoil.co.errors import PlanningError
from icoil.co.geometry import Box, Footprint, LotBounds, Pose2D
from icoil.co.lowlevel import BRAKE, HOLD, Command, LowLevelConfig, to_command
from icoil.co.mpc import MPC, MPCConfig
from icoil.co.plant import BicyclePlant, PlantConfig
from icoil.co.planner import PlannerConfig, ReferencePath, needs_replan, plan_path
from icoil.co.tracking import TrackingConfig, project, reference, remaining_m

__all__ = ["ParkingTask", "COConfig", "COStatus", "COController"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ParkingTask:
    """Where to park: the goal pose of base_link and the lot walls."""

    goal: Pose2D
    lot: LotBounds = LotBounds()


@dataclasses.dataclass(frozen=True, kw_only=True)
class COConfig:
    footprint: Footprint = Footprint()
    planner: PlannerConfig = PlannerConfig()
    mpc: MPCConfig = MPCConfig()
    tracking: TrackingConfig = TrackingConfig()
    lowlevel: LowLevelConfig = LowLevelConfig()
    cusp_tol_m: float = 0.05           # switch segment within this of the cusp, when stopped
    # ... and only this close to the segment's end: "within cusp_tol_m" is measured along the
    # end's tangent, and a start 2 m away on the line across it passed (bench hard 1019: the car
    # switched to the last, reverse segment at the start and stood for 60 s, in every campaign)
    cusp_near_m: float = 0.25
    stopped_mps: float = 0.03
    goal_tol_m: float = 0.03
    goal_yaw_tol_rad: float = 0.08
    replan_period_ns: int = 1_000_000_000
    max_failures_before_replan: int = 10
    # stopped short of the goal this long (a pedestrian in the way that will not pass): plan
    # around the moving obstacles as they stand now
    stuck_replan_ns: int = 2_000_000_000
    # when no path clears every box, plan around those within this distance only
    near_boxes_m: float = 1.2
    # Actuation delay (s): from the state's stamp until a command computed from it acts on the
    # car. With d > 0 the MPC starts from the state predicted d ahead under the commands
    # already sent (the shared powertrain model, icoil.co.plant), as delay-compensated MPC
    # does. 0 in sim, where the command acts at the next frame; the vcan HIL loop needs about
    # two 50 ms frames (docs/co.md "Actuation delay"). The controller node adds its measured
    # compute latency per frame (``step(..., latency_ns=)``; on unless ``icoil drive
    # --no-latency-compensation``, docs/co.md "Compute latency").
    actuation_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.actuation_delay_s) and 0.0 <= self.actuation_delay_s <= 1.0):
            raise ValueError(f"actuation_delay_s must lie in [0, 1] s, not {self.actuation_delay_s}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class COStatus:
    phase: str                 # "planning_failed" | "driving" | "parked" | "invalid_input"
    mpc_status: str = ""
    mpc_ok: bool = False
    solve_time_s: float = 0.0
    solver: str = ""
    n_obstacles: int = 0
    segment: int = 0
    n_segments: int = 0
    replans: int = 0
    goal_distance_m: float = math.nan
    predicted: np.ndarray | None = None


def _angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class COController:
    """Plans once, re-plans when blocked/strayed/stuck, tracks with the MPC, holds at the goal."""

    def __init__(self, cfg: COConfig = COConfig()):
        self.cfg = cfg
        self.mpc = MPC(cfg.mpc, cfg.footprint)
        self._plant_cfg = PlantConfig(WHEELBASE_M=cfg.footprint.WHEELBASE_M)
        self._delay_ns = int(round(cfg.actuation_delay_s * 1e9))
        self.path: ReferencePath | None = None
        self.segment = 0
        self._idx = 0
        self._task: ParkingTask | None = None
        self._last_plan_ns: int | None = None
        self._failures = 0
        self.replans = 0
        self._delta_cmd = 0.0
        self._moving_ns: int | None = None
        # the commands sent: (state stamp, when it acts on the car, command), in the order sent
        self._sent: collections.deque[tuple[int, int, Command]] = collections.deque(maxlen=64)

    def reset(self) -> None:
        self.path, self.segment, self._idx, self._task = None, 0, 0, None
        self._last_plan_ns, self._failures, self.replans = None, 0, 0
        self._moving_ns = None
        self._sent.clear()
        self.mpc.reset()

    def record_sent(self, stamp_ns: int, command: Command, latency_ns: int = 0) -> None:
        """The command that actually went out for ``stamp_ns`` (iCOIL sends IL's in IL mode)
        and the compute latency it went out after; it acts at stamp + latency +
        ``actuation_delay_s``. ``step`` records its own with its expected latency; this
        replaces it (the controller node calls it with the measured latency)."""
        acts = stamp_ns + max(0, int(latency_ns)) + self._delay_ns
        if self._sent and self._sent[-1][0] == stamp_ns:
            self._sent.pop()
        if not self._sent or stamp_ns > self._sent[-1][0]:
            self._sent.append((stamp_ns, acts, command))

    def _schedule(self, now_ns: int) -> tuple[Command, list]:
        """(the command acting at ``now_ns``, [(acts_ns, command)] acting after it, in order), of
        the commands sent for states before ``now_ns``. A command never acts after a newer one
        (the car keeps the newest it received), so one due later than a newer one is dropped."""
        eff, first_newer = [], math.inf
        for s, a, c in reversed(self._sent):
            if s < now_ns and a < first_newer:
                eff.append((a, c))
                first_newer = a
        acting, later = BRAKE, []  # before the first command, the car brakes
        for a, c in reversed(eff):
            if a <= now_ns:
                acting = c
            else:
                later.append((a, c))
        return acting, later

    def predict(self, now_ns: int, x: float, y: float, yaw: float, v: float, delta: float,
                latency_ns: int = 0) -> tuple:
        """The state ``latency_ns`` + ``actuation_delay_s`` after ``now_ns``, when a command
        computed now acts: the commands already sent act in turn, each from its own time (the
        car brakes before the first). The shared powertrain model (gear rule, pedal rates,
        servo rate) integrates it."""
        d_ns = self._delay_ns + max(0, int(latency_ns))
        acting, later = self._schedule(now_ns)
        later = [(a, c) for a, c in later if a < now_ns + d_ns]
        plant = BicyclePlant(x, y, yaw, self._plant_cfg)
        plant.v, plant.delta = v, delta
        if abs(v) > plant.cfg.GEAR_SWITCH_SPEED_MPS:
            plant.gear = 1 if v > 0 else -1
        else:
            plant.gear = -1 if acting.reverse else 1
        t = now_ns
        for t_act, c in later:  # each acts before now_ns + d_ns (sent before now_ns)
            plant.step(acting, (t_act - t) / 1e9)
            t, acting = t_act, c
        if now_ns + d_ns > t:  # (no delay: nothing to integrate)
            plant.step(acting, (now_ns + d_ns - t) / 1e9)
        return plant.x, plant.y, plant.yaw, plant.v, plant.delta

    def _plan(self, now_ns: int, pose: Pose2D, boxes, task: ParkingTask, freeze_dynamic: bool = False) -> bool:
        self._last_plan_ns = now_ns
        if freeze_dynamic:  # plan around pedestrians where they stand (they are ignored otherwise)
            boxes = [dataclasses.replace(b, vx=0.0, vy=0.0, kind="held_" + b.kind) for b in boxes]
        try:
            self.path = plan_path(pose, task.goal, boxes, task.lot, self.cfg.footprint, self.cfg.planner)
        except PlanningError as exc:
            # Far boxes are the least certain (perception from 2 m: a parked car's heading can be
            # off by 90 deg). Plan around the near ones; the far ones are checked again as the car
            # approaches ("blocked" re-plans) and the MPC keeps clear of every box meanwhile.
            near = [b for b in boxes if math.hypot(b.x - pose.x, b.y - pose.y) <= self.cfg.near_boxes_m]
            try:
                if len(near) == len(boxes):
                    raise
                self.path = plan_path(pose, task.goal, near, task.lot, self.cfg.footprint, self.cfg.planner)
                log.info("CO planned around the %d boxes within %.1f m only (%s)", len(near),
                         self.cfg.near_boxes_m, exc)
            except PlanningError as exc2:
                log.warning("CO planning failed: %s", exc2)
                self.path = None
                return False
        self.segment, self._idx, self._failures = 0, 0, 0
        self.mpc.reset()
        log.info("CO planned %.2f m, %d segments, %.1f ms", self.path.length_m,
                 len(self.path.segments), 1e3 * self.path.plan_time_s)
        return True

    def step(self, now_ns: int, ego, boxes: list[Box], task: ParkingTask,
             latency_ns: int = 0) -> tuple[Command, COStatus]:
        """``latency_ns``: the compute latency expected before this command goes out (the
        controller node's recent measurement; 0 = none); with ``actuation_delay_s`` it is how far
        ahead the MPC starts."""
        cmd, status = self._step(now_ns, ego, boxes, task, max(0, int(latency_ns)))
        self.record_sent(now_ns, cmd, latency_ns)
        while len(self._sent) > 1 and self._sent[1][1] <= now_ns:
            self._sent.popleft()  # a newer one acts already: the older one never acts again
        return cmd, status

    def _step(self, now_ns: int, ego, boxes: list[Box], task: ParkingTask,
              latency_ns: int = 0) -> tuple[Command, COStatus]:
        cfg = self.cfg
        x, y, yaw, v = (float(e) for e in ego[:4])
        delta = ego[4] if len(ego) > 4 and ego[4] is not None else self._delta_cmd
        if not all(math.isfinite(q) for q in (x, y, yaw, v, float(delta))):
            return BRAKE, COStatus(phase="invalid_input", mpc_status="non-finite ego state")
        pose = Pose2D(x=x, y=y, yaw=yaw)
        gd = math.hypot(task.goal.x - x, task.goal.y - y)
        if (gd < cfg.goal_tol_m and abs(_angle(task.goal.yaw - yaw)) < cfg.goal_yaw_tol_rad
                and abs(v) < cfg.stopped_mps):
            return HOLD, COStatus(phase="parked", goal_distance_m=gd, replans=self.replans)
        cooled = self._last_plan_ns is None or now_ns - self._last_plan_ns >= cfg.replan_period_ns
        if task != self._task:
            self._task = task
            self._plan(now_ns, pose, boxes, task)
        elif self.path is None and cooled:
            self._plan(now_ns, pose, boxes, task)
        elif self.path is not None and cooled:
            why = needs_replan(pose, self.path, boxes, task.lot, self.segment, cfg.footprint, cfg.planner)
            if why is None and self._failures >= cfg.max_failures_before_replan:
                why = "stuck"
            if why is None and self._moving_ns is not None and now_ns - self._moving_ns > cfg.stuck_replan_ns:
                why = "waiting"
            if why is not None and abs(v) < 2 * cfg.stopped_mps:
                log.info("CO re-plans: %s", why)
                self.replans += 1
                if not (why in ("waiting", "stuck") and self._plan(now_ns, pose, boxes, task, freeze_dynamic=True)):
                    self._plan(now_ns, pose, boxes, task)
                self._moving_ns = now_ns
        if abs(v) >= cfg.stopped_mps or self._moving_ns is None:
            self._moving_ns = now_ns
        if self.path is None:
            return BRAKE, COStatus(phase="planning_failed", goal_distance_m=gd, replans=self.replans)

        seg = self.path.segments[self.segment]
        last = self.segment == len(self.path.segments) - 1
        end = seg.xy_yaw[-1]
        if (not last and remaining_m(seg, x, y) < cfg.cusp_tol_m and abs(v) < cfg.stopped_mps
                and math.hypot(end[0] - x, end[1] - y) < cfg.cusp_near_m):
            self.segment += 1
            self._idx = 0
            self.mpc.reset()
            seg = self.path.segments[self.segment]
        if self._delay_ns + latency_ns > 0:  # where the car will be when this command acts
            x, y, yaw, v, delta = self.predict(now_ns, x, y, yaw, v, float(delta), latency_ns)
        self._idx = project(seg, x, y, self._idx, cfg.tracking.window)
        ref = reference(seg, self._idx, cfg.mpc.horizon, cfg.mpc.dt_s, cfg.tracking)
        res = self.mpc.solve(np.array([x, y, yaw, v, float(delta)]), ref, boxes, task.lot, seg.direction)
        status = dict(mpc_status=res.status, mpc_ok=res.ok, solve_time_s=res.solve_time_s,
                      solver=res.solver, n_obstacles=res.n_obstacles, segment=self.segment,
                      n_segments=len(self.path.segments), replans=self.replans,
                      goal_distance_m=gd, predicted=res.states if res.ok else None)
        if not res.ok:
            self._failures += 1
            return (Command(brake=1.0, steer=-self._delta_cmd / cfg.lowlevel.MAX_STEER_RAD,
                            reverse=v < 0), COStatus(phase="driving", **status))
        self._failures = 0
        f = cfg.lowlevel.control_dt_s / cfg.mpc.dt_s
        v_des = float(res.states[0, 3] + f * (res.states[1, 3] - res.states[0, 3]))
        d_des = float(res.states[0, 4] + f * (res.states[1, 4] - res.states[0, 4]))
        if seg.direction * v_des < 0.0:
            v_des = 0.0
        self._delta_cmd = d_des
        return to_command(v_des, d_des, v, cfg.lowlevel), COStatus(phase="driving", **status)
