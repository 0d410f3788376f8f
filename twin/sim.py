"""TwinSim: the pure twin core. One PyBullet DIRECT client, no threads, no transport.

``reset(scenario)`` builds the world; ``set_command`` sets the drive command; ``step()``
advances ONE control frame (1 / control_hz s) as physics_hz / control_hz physics substeps and
returns the judge's status. Object ids (segmentation masks, ground truth, contacts): ego 0,
obstacles 1..n in scenario order, walls 100..103, floor 200, lines 201, goal mark 202, -1 none.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from twin.cameras import NO_OBJECT_ID, CameraFrame, CameraRig
from twin.config import TwinConfig
from twin.errors import InvalidCommandError, SimStateError
from twin.geometry import point_box_distance, yaw_from_quat
from twin.judge import Contact, EpisodeStatus, Judge
from twin.lot import build_lot
from twin.noise import STREAM_BOX, STREAM_IMAGE, apply_box_noise, apply_image_noise, frame_rng
from twin.obstacles import (WALL, ObjectState, ParkedCarSpec, PedestrianWalker, spawn_parked_car,
                            spawn_pedestrian)
from twin.record import EpisodeRecord
from twin.scenarios import Scenario
from twin.vehicle import DriveCommand, EgoCar, Powertrain

__all__ = ["TwinSim", "EgoState", "EGO_ID", "WALL_ID_BASE", "FLOOR_ID", "LINE_ID", "GOAL_MARK_ID"]

log = logging.getLogger(__name__)

EGO_ID, WALL_ID_BASE, FLOOR_ID, LINE_ID, GOAL_MARK_ID = 0, 100, 200, 201, 202
_BRAKE = DriveCommand(brake=1.0)


@dataclass(frozen=True, kw_only=True)
class EgoState:
    """Ego ground truth at ``stamp_ns``: base_link pose (m, rad, world), signed speed along the
    heading (m/s, + forward), yaw rate (rad/s), bicycle steer angle (rad, + left), gear (+1/-1),
    and the powertrain's target speed (m/s)."""

    stamp_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    yaw_rate_radps: float
    steer_rad: float
    gear: int
    target_speed_mps: float


class TwinSim:
    """The digital twin core; use as a context manager or call :meth:`close`."""

    def __init__(self, config: TwinConfig | None = None) -> None:
        self.config = config or TwinConfig()
        self._cid: int | None = pb.connect(pb.DIRECT)
        self._scenario: Scenario | None = None
        self._powertrain = Powertrain(self.config.vehicle)
        self._rig: CameraRig | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> "TwinSim":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self._cid is not None:
            if self._rig is not None:
                self._rig.close()
            pb.disconnect(physicsClientId=self._cid)
            self._cid = None

    @property
    def physics_client(self) -> int:
        """The PyBullet client id (for tests and debugging tools; do not step it yourself)."""
        if self._cid is None:
            raise SimStateError("the sim is closed")
        return self._cid

    @property
    def scenario(self) -> Scenario:
        self._check()
        assert self._scenario is not None
        return self._scenario

    def _check(self) -> int:
        if self._cid is None:
            raise SimStateError("the sim is closed")
        if self._scenario is None:
            raise SimStateError("call reset(scenario) first")
        return self._cid

    def reset(self, scenario: Scenario) -> EpisodeStatus:
        """Build the world of ``scenario`` and start its episode at sim time 0."""
        if self._cid is None:
            raise SimStateError("the sim is closed")
        cfg, cid = self.config, self._cid
        if self._rig is not None:
            self._rig.close()
        pb.resetSimulation(physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics.physics_hz, deterministicOverlappingPairs=1,
                                     physicsClientId=cid)
        pb.setGravity(0, 0, -cfg.physics.gravity_mps2, physicsClientId=cid)
        self._lot = build_lot(cid, cfg.lot, scenario.goal_slot)
        self._ego = EgoCar(cid, cfg.vehicle, *scenario.start_pose)
        self._kinds = {EGO_ID: "ego", FLOOR_ID: "floor", LINE_ID: "line", GOAL_MARK_ID: "goal_mark"}
        body_ids = {self._ego.body: EGO_ID, self._lot.floor: FLOOR_ID, self._lot.lines: LINE_ID}
        if self._lot.goal_mark is not None:
            body_ids[self._lot.goal_mark] = GOAL_MARK_ID
        for i, b in enumerate(self._lot.walls):
            body_ids[b] = WALL_ID_BASE + i
            self._kinds[WALL_ID_BASE + i] = WALL
        self._walkers: list[tuple[int, PedestrianWalker]] = []
        sc = cfg.scenario
        for spec in scenario.obstacles:
            if isinstance(spec, ParkedCarSpec):
                body = spawn_parked_car(cid, spec, sc.parked_rgba)
            else:
                walker = PedestrianWalker(spec)
                x, y, _, _ = walker.current()
                body = spawn_pedestrian(cid, spec, sc.pedestrian_rgba, x, y)
                self._walkers.append((body, walker))
            body_ids[body] = spec.obstacle_id
            self._kinds[spec.obstacle_id] = spec.kind
        # index b + 1 for body b; the last entry (-1) catches bodies created after reset.
        self._body_to_object = np.full(max(body_ids) + 3, NO_OBJECT_ID, dtype=np.int32)
        for b, oid in body_ids.items():
            self._body_to_object[b + 1] = oid
        self._solid = {b: oid for b, oid in body_ids.items() if oid not in (EGO_ID, FLOOR_ID, LINE_ID, GOAL_MARK_ID)}
        self._rig = CameraRig(cid, cfg.cameras)
        self._scenario = scenario
        self._powertrain.reset()
        self._command = DriveCommand()
        self._frame = 0
        self._last_command_ns = 0
        self._stale = False
        self._invalid = 0
        self._stale_frames = 0
        self._hash = hashlib.sha256()
        self._judge = Judge(judge=cfg.judge, lot=cfg.lot, vehicle=cfg.vehicle, goal_slot=scenario.goal_slot,
                            goal=scenario.goal_pose)
        self._record_pose()
        log.info("reset: level %s seed %d, %d obstacles", scenario.level, scenario.seed, len(scenario.obstacles))
        return self._judge_frame(())

    # -- commands and stepping ----------------------------------------------------------------
    @property
    def sim_time_ns(self) -> int:
        """Sim time (ns) of the current frame; 0 after reset."""
        return self._frame * self.config.physics.frame_ns

    @property
    def frame_index(self) -> int:
        return self._frame

    @property
    def invalid_commands(self) -> int:
        return self._invalid

    def set_command(self, command: DriveCommand) -> None:
        """Use ``command`` from the next step on. Anything but a DriveCommand raises
        InvalidCommandError (counted; the previous command stays in effect)."""
        self._check()
        if not isinstance(command, DriveCommand):
            self._invalid += 1
            raise InvalidCommandError(f"expected a DriveCommand, got {type(command).__name__}")
        self._command = command
        self._last_command_ns = self.sim_time_ns

    def count_invalid_command(self) -> None:
        """Count a malformed command the caller rejected itself (e.g. DriveCommand(...) raised)."""
        self._invalid += 1

    def _effective_command(self) -> DriveCommand:
        timeout_ns = round(self.config.vehicle.command_timeout_s * 1e9)
        stale = timeout_ns > 0 and self.sim_time_ns - self._last_command_ns > timeout_ns
        if stale != self._stale:
            (log.warning if stale else log.info)("command %s at sim t=%.2f s",
                                                 "stale: braking" if stale else "fresh again", self.sim_time_ns / 1e9)
            self._stale = stale
        if stale:
            self._stale_frames += 1
            return _BRAKE
        return self._command

    def step(self, switch: tuple[int, DriveCommand] | None = None) -> EpisodeStatus:
        """Advance one control frame; returns the judge's status (the outcome latches).

        ``switch = (k, command)`` makes ``command`` take effect after ``k`` of this frame's
        physics substeps (0 <= k < substeps): how a command that needed compute time lands
        part-way through a frame (twin/node.py's measured compute latency).
        """
        cid = self._check()
        cmd = self._effective_command()
        ph = self.config.physics
        dt = 1.0 / ph.physics_hz
        if switch is not None and not 0 <= switch[0] < ph.substeps:
            raise SimStateError(f"switch substep {switch[0]} outside 0..{ph.substeps - 1}")
        contacts: dict[int, Contact] = {}
        for k in range(ph.substeps):
            if switch is not None and k == switch[0]:
                self.set_command(switch[1])
                cmd = self._effective_command()
            self._powertrain.step(cmd, dt)
            self._ego.apply(self._powertrain.steer_rad, self._powertrain.speed_mps)
            self._move_pedestrians(dt)
            pb.stepSimulation(physicsClientId=cid)
            for c in pb.getContactPoints(bodyA=self._ego.body, physicsClientId=cid):
                oid = self._solid.get(c[2])
                if oid is not None and oid not in contacts:
                    contacts[oid] = Contact(object_id=oid, kind=self._kinds[oid], position_m=tuple(c[5]))
        self._frame += 1
        self._record_pose()
        return self._judge_frame(tuple(contacts.values()))

    def _move_pedestrians(self, dt: float) -> None:
        if not self._walkers:
            return
        veh, sc = self.config.vehicle, self.config.scenario
        pos, quat = pb.getBasePositionAndOrientation(self._ego.body, physicsClientId=self._cid)
        yaw = yaw_from_quat(quat)
        for body, w in self._walkers:
            blocked = False
            if sc.pedestrian_yield_to_ego:
                fp = (pos[0], pos[1], yaw, veh.footprint_x_min_m, veh.footprint_x_max_m, veh.footprint_half_width_m)
                nx, ny = w.next_position(dt)
                cx, cy, _, _ = w.current()
                d_next, d_now = point_box_distance(nx, ny, *fp), point_box_distance(cx, cy, *fp)
                # a pedestrian stops rather than step toward the car; stepping away is always fine
                blocked = d_next - w.spec.radius_m < sc.pedestrian_yield_clearance_m and d_next < d_now
            w.advance(dt, blocked, sc.pedestrian_turn_back_s)
            x, y, _, _ = w.current()
            pb.resetBasePositionAndOrientation(body, (x, y, w.spec.height_m / 2), (0, 0, 0, 1), physicsClientId=self._cid)

    def _record_pose(self) -> None:
        pos, quat, lin, ang = self._ego.raw_state()
        self._hash.update(np.array([*pos, *quat, *lin, *ang], dtype="<f8").tobytes())

    def _judge_frame(self, contacts: tuple[Contact, ...]) -> EpisodeStatus:
        s = self.ego_state()
        return self._judge.update(t_ns=self.sim_time_ns, x_m=s.x_m, y_m=s.y_m, yaw_rad=s.yaw_rad,
                                  speed_mps=s.speed_mps, contacts=contacts)

    def place_ego(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Teleport the ego car to a pose at rest (tests and placed-pose judging)."""
        self._check()
        self._ego.place(x_m, y_m, yaw_rad)
        self._powertrain.reset()

    # -- observations ---------------------------------------------------------------------------
    def ego_state(self) -> EgoState:
        self._check()
        pos, quat, lin, ang = self._ego.raw_state()
        yaw = yaw_from_quat(quat)
        return EgoState(stamp_ns=self.sim_time_ns, x_m=pos[0], y_m=pos[1], yaw_rad=yaw,
                        speed_mps=lin[0] * math.cos(yaw) + lin[1] * math.sin(yaw), yaw_rate_radps=ang[2],
                        steer_rad=self._powertrain.steer_rad, gear=self._powertrain.gear,
                        target_speed_mps=self._powertrain.speed_mps)

    def object_kinds(self) -> dict[int, str]:
        """Our object id -> kind, for segmentation masks and contacts."""
        self._check()
        return dict(self._kinds)

    def objects(self, include_walls: bool = True) -> list[ObjectState]:
        """Ground truth of every obstacle (parked cars, pedestrians, and walls if asked)."""
        self._check()
        out: list[ObjectState] = []
        walkers = {w.spec.obstacle_id: w for _, w in self._walkers}
        for spec in self.scenario.obstacles:
            if isinstance(spec, ParkedCarSpec):
                out.append(ObjectState(object_id=spec.obstacle_id, kind=spec.kind, x_m=spec.x_m, y_m=spec.y_m,
                                       z_m=spec.height_m / 2, yaw_rad=spec.yaw_rad, length_m=spec.length_m,
                                       width_m=spec.width_m, height_m=spec.height_m))
            else:
                x, y, vx, vy = walkers[spec.obstacle_id].current()
                d = 2 * spec.radius_m
                out.append(ObjectState(object_id=spec.obstacle_id, kind=spec.kind, x_m=x, y_m=y, z_m=spec.height_m / 2,
                                       yaw_rad=math.atan2(vy, vx) if (vx or vy) else 0.0, length_m=d, width_m=d,
                                       height_m=spec.height_m, vx_mps=vx, vy_mps=vy))
        if include_walls:
            for i, g in enumerate(self._lot.wall_geoms):
                hx, hy, hz = g.half_extents_m
                out.append(ObjectState(object_id=WALL_ID_BASE + i, kind=WALL, x_m=g.centre_m[0], y_m=g.centre_m[1],
                                       z_m=g.centre_m[2], yaw_rad=0.0, length_m=2 * hx, width_m=2 * hy, height_m=2 * hz))
        return out

    def detections(self) -> list[ObjectState]:
        """Obstacle boxes as a detector would give them: ground truth without walls, with the
        box noise of twin/noise.py when the scenario asks for it (hard level)."""
        boxes = self.objects(include_walls=False)
        if not self.scenario.box_noise:
            return boxes
        rng = frame_rng(self.scenario.seed, STREAM_BOX, self._frame)
        return apply_box_noise(boxes, rng, self.config.box_noise, self.config.lot)

    def render(self, names: tuple[str, ...] | None = None) -> dict[str, CameraFrame]:
        """Render the cameras (all by default), with image noise when the scenario asks."""
        self._check()
        assert self._rig is not None
        pos, quat, _, _ = self._ego.raw_state()
        T = np.eye(4)
        T[:3, :3] = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        T[:3, 3] = pos
        frames = self._rig.render(T, self.sim_time_ns, self._body_to_object, names)
        if self.scenario.image_noise:
            order = {m.name: i for i, m in enumerate(self.config.cameras.mounts)}
            for name, f in frames.items():
                rng = frame_rng(self.scenario.seed, STREAM_IMAGE, self._frame, order[name])
                frames[name] = dataclasses.replace(f, rgb=apply_image_noise(f.rgb, rng, self.config.image_noise))
        return frames

    def status(self) -> EpisodeStatus:
        """The judge's latest status (outcome None while the episode runs)."""
        self._check()
        last = self._judge.last
        assert last is not None
        return last

    def trajectory_hash(self) -> str:
        """sha256 (hex) of the ego pose/velocity history (float64 bytes, one row per frame)."""
        self._check()
        return self._hash.copy().hexdigest()

    def episode_record(self) -> EpisodeRecord:
        """The episode so far as an :class:`EpisodeRecord`."""
        sc, st = self.scenario, self.status()
        return EpisodeRecord(
            seed=sc.seed, level=sc.level, outcome=st.outcome, parking_time_s=st.parking_time_s,
            position_error_m=st.position_error_m, heading_error_deg=st.heading_error_deg, sim_time_s=st.sim_time_s,
            start_kind=sc.start_kind, start_pose=sc.start_pose, goal_slot=sc.goal_slot, goal_pose=sc.goal_pose,
            n_static=sc.n_static, n_moving=sc.n_moving,
            collisions=tuple((c.object_id, c.kind) for c in st.collisions), invalid_commands=self._invalid,
            stale_command_frames=self._stale_frames, trajectory_hash=self.trajectory_hash())
