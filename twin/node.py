"""The twin on the key space: publishes what the car's sensors and the lot's ground truth
would, takes the controller's command, and judges the episode.

Two clocks:

* **real time**: a frame every 1/control_hz s of wall time; the latest command received is
  applied (the sim brakes on its own when none came for ``command_timeout_s``).
* **lockstep**: frame i is published, then the twin waits for the command whose
  ``header.stamp`` is frame i's stamp, then steps. Deterministic and as fast as the
  controller. So that lockstep does not hide compute time (the paper's point: CO at 18 Hz),
  with ``compute_latency="measured"`` the command takes effect after the wall time between
  publishing frame i and receiving its answer, counted in sim time (rounded up to physics
  substeps); ``"zero"`` applies it at the frame boundary, for bit-exact repeatable runs.

Per frame, in this order: /clock, camera images and infos, segmentation (optional), ground
truth boxes, /tf, vehicle and episode status, the parking task and /tf_static (first frame
and every second), and odometry last: a controller that sees frame i's odometry has every
other topic of frame i already on the wire.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from keyspace import msgs, topics
from keyspace.keys import SENSOR_QOS
from keyspace.node import MessageInfo, Node
from keyspace.ratelimit import RateLimitedLog

from twin.cameras import CameraFrame
from twin.errors import InvalidCommandError
from twin.record import EpisodeRecord
from twin.scenarios import Scenario
from twin.sim import TwinSim
from twin.vehicle import DriveCommand

log = logging.getLogger(__name__)

OUTCOME_CODES = {None: 0, "success": 1, "collision": 2, "timeout": 3}


@dataclass(frozen=True, kw_only=True)
class TwinNodeConfig:
    """How the twin runs on the key space."""

    namespace: str = topics.TWIN_NS
    lockstep: bool = False
    compute_latency: str = "measured"  # "measured" | "zero"
    command_wait_s: float = 10.0  # lockstep: wall time to wait for a frame's command
    cameras: bool = True
    segmentation: bool = False
    camera_every_n_frames: int = 1
    final_status_repeats: int = 3
    task_period_frames: int = 20

    def __post_init__(self) -> None:
        if self.compute_latency not in ("measured", "zero"):
            raise ValueError(f"compute_latency must be 'measured' or 'zero', not {self.compute_latency!r}")


class _CommandInbox:
    """Commands from the key space, validated; the newest per stamp wins."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.latest: tuple[int, DriveCommand, int] | None = None  # (stamp, command, recv perf ns)
        self.received = 0
        self.invalid = 0
        self._warn = RateLimitedLog(log, 2.0)

    def on_message(self, msg, info: MessageInfo) -> None:
        now = time.perf_counter_ns()
        try:
            cmd = DriveCommand(throttle=float(msg.throttle), steer=float(msg.steer), brake=float(msg.brake),
                               hand_brake=bool(msg.hand_brake), reverse=bool(msg.reverse))
        except InvalidCommandError as exc:
            with self._cond:
                self.invalid += 1
            self._warn.warning("invalid command ignored (%d so far): %s", self.invalid, exc)
            return
        with self._cond:
            self.received += 1
            self.latest = (msgs.stamp_ns(msg.header), cmd, now)
            self._cond.notify_all()

    def wait_for_stamp(self, stamp_ns: int, timeout_s: float, stop: Callable[[], bool]):
        """The command answering ``stamp_ns`` (or a later frame), or None after the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self.latest is not None and self.latest[0] >= stamp_ns:
                    return self.latest
                left = deadline - time.monotonic()
                if left <= 0 or stop():
                    return None
                self._cond.wait(min(left, 0.05))


def due_command(pending: list, t_ns: int, frame_ns: int, substeps: int):
    """The command that takes effect in the frame [t_ns, t_ns + frame_ns), from ``pending``
    ((effective sim time ns, command) in the order the commands arrived) -> ((substep k, command)
    or None, what stays pending). Of the commands due in the frame the newest wins, and a command
    that arrived before it is dropped even when it is due later: with a measured latency that
    falls (a 200 ms answer, then a 20 ms one) the older command would otherwise act after the
    newer one, which no car does (its ECU keeps the newest command it received)."""
    due = [j for j, p in enumerate(pending) if p[0] < t_ns + frame_ns]
    if not due:
        return None, pending
    j = due[-1]
    eff, cmd = pending[j]
    k = min(substeps - 1, max(0, math.ceil((eff - t_ns) * substeps / frame_ns)))
    return (k, cmd), pending[j + 1:]


class TwinNode:
    """Runs episodes of a :class:`TwinSim` on a key-space :class:`Node`."""

    def __init__(self, sim: TwinSim, node: Node, config: TwinNodeConfig | None = None):
        self.sim, self.node = sim, node
        self.config = cfg = config or TwinNodeConfig()
        ns = cfg.namespace
        self.inbox = _CommandInbox()
        self.missed_commands = 0
        self.latencies_ns: list[int] = []
        self._warn_missed = RateLimitedLog(log, 2.0)
        pub = node.create_publisher
        self._cam_names = tuple(m.name for m in sim.config.cameras.mounts)
        self.p_clock = pub(topics.CLOCK.resolve(ns), topics.CLOCK.typename)
        self.p_images = {c: pub(topics.CAMERA_IMAGE.resolve(ns, c), topics.CAMERA_IMAGE.typename, SENSOR_QOS)
                         for c in self._cam_names} if cfg.cameras else {}
        self.p_infos = {c: pub(topics.CAMERA_INFO.resolve(ns, c), topics.CAMERA_INFO.typename, SENSOR_QOS)
                        for c in self._cam_names} if cfg.cameras else {}
        self.p_seg = {c: pub(topics.GT_SEGMENTATION.resolve(ns, c), topics.GT_SEGMENTATION.typename, SENSOR_QOS)
                      for c in self._cam_names} if cfg.cameras and cfg.segmentation else {}
        self.p_gt = pub(topics.GT_DETECTIONS.resolve(ns), topics.GT_DETECTIONS.typename)
        self.p_tf = pub(topics.TF.resolve(ns), topics.TF.typename)
        self.p_tf_static = pub(topics.TF_STATIC.resolve(ns), topics.TF_STATIC.typename)
        self.p_vehicle = pub(topics.VEHICLE_STATUS.resolve(ns), topics.VEHICLE_STATUS.typename)
        self.p_episode = pub(topics.EPISODE_STATUS.resolve(ns), topics.EPISODE_STATUS.typename)
        self.p_task = pub(topics.PARKING_TASK.resolve(ns), topics.PARKING_TASK.typename)
        self.p_diag = pub(topics.DIAGNOSTICS.resolve(ns), topics.DIAGNOSTICS.typename)
        self.p_odom = pub(topics.ODOM.resolve(ns), topics.ODOM.typename)
        self.p_objects: dict = {}  # object id -> publisher of its true odometry, made on first sight
        self.s_cmd = node.create_subscription(topics.CONTROL_CMD.resolve(ns), topics.CONTROL_CMD.typename,
                                              self.inbox.on_message)
        self._prefix = ns.strip("/").replace("/", "_")
        self.stop_requested = False

    # -- frames -----------------------------------------------------------------------------
    def frame_id(self, name: str) -> str:
        """tf frame names under the vehicle namespace: ``twin/base_link``."""
        return f"{self._prefix}/{name}" if self._prefix else name

    def publish_frame(self, status) -> None:
        self.publish_world(status)
        self.publish_vehicle()

    def publish_world(self, status) -> None:
        """Everything but the ego's own state: clock, cameras, ground truth, episode, task."""
        sim, cfg, now = self.sim, self.config, self.sim.sim_time_ns
        frame = sim.frame_index
        self.p_clock.publish(msgs.clock(now), now)
        if self.p_images and frame % cfg.camera_every_n_frames == 0:
            for cam in sim.render().values():
                self._publish_camera(cam, now)
        for o in sim.objects(include_walls=False):  # the truth, always exact (boxes may be noisy)
            pub = self.p_objects.get(o.object_id)
            if pub is None:
                pub = self.p_objects[o.object_id] = self.node.create_publisher(
                    topics.GT_OBJECT_ODOM.resolve(cfg.namespace, object_id=f"obj{o.object_id}"),
                    topics.GT_OBJECT_ODOM.typename)
            speed = math.hypot(o.vx_mps, o.vy_mps)
            pub.publish(msgs.odometry(now, o.x_m, o.y_m, o.yaw_rad, speed, 0.0, self.frame_id("odom"),
                                      self.frame_id(f"obj{o.object_id}")), now)
        odom = self.frame_id("odom")
        self.p_gt.publish(msgs.detection_array(now, odom, [
            msgs.detection(now, odom, b.x_m, b.y_m, b.yaw_rad, b.length_m, b.width_m, b.kind, 1.0,
                           str(b.object_id)) for b in sim.detections()]), now)
        self.p_episode.publish(self._episode_status(status, now), now)
        if frame % cfg.task_period_frames == 0:
            self.p_task.publish(self._task(now), now)
            if self.p_images:
                self.p_tf_static.publish(self._tf([
                    (self.frame_id("base_link"), self.frame_id(f"{m.name}_optical"), T)
                    for m, T in self._camera_extrinsics()], now), now)
            self.p_diag.publish(self._diagnostics(now), now)

    def publish_vehicle(self) -> None:
        """The ego's state as the car would report it: tf, vehicle status, and odometry last."""
        now, ego = self.sim.sim_time_ns, self.sim.ego_state()
        self.p_tf.publish(self._tf([(self.frame_id("odom"), self.frame_id("base_link"),
                                     _pose_matrix(ego.x_m, ego.y_m, ego.yaw_rad))], now), now)
        self.p_vehicle.publish(self._vehicle_status(ego, now), now)
        self.p_odom.publish(msgs.odometry(now, ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, ego.yaw_rate_radps,
                                          self.frame_id("odom"), self.frame_id("base_link")), now)

    def _publish_camera(self, cam: CameraFrame, now: int) -> None:
        optical = self.frame_id(f"{cam.name}_optical")
        self.p_images[cam.name].publish(msgs.image(cam.rgb, now, optical, "rgb8"), now)
        self.p_infos[cam.name].publish(camera_info(cam, now, optical), now)
        if self.p_seg and cam.segmentation is not None:
            self.p_seg[cam.name].publish(msgs.image(cam.segmentation.astype(np.int32), now, optical, "32SC1"), now)

    def _camera_extrinsics(self):
        frames = getattr(self, "_extrinsics", None)
        if frames is None:
            cams = self.sim.render()
            frames = self._extrinsics = [(m, cams[m.name].T_base_cam) for m in self.sim.config.cameras.mounts]
        return frames

    def _tf(self, transforms, now: int):
        TS = msgs.T("geometry_msgs/msg/TransformStamped")
        out = []
        for parent, child, T in transforms:
            q = _quat_from_matrix(T[:3, :3])
            out.append(TS(header=msgs.header(now, parent), child_frame_id=child,
                          transform=msgs.T("geometry_msgs/msg/Transform")(
                              translation=msgs.vector3(*T[:3, 3]),
                              rotation=msgs.T("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]))))
        return msgs.T("tf2_msgs/msg/TFMessage")(transforms=out)

    def _vehicle_status(self, ego, now: int):
        VS = msgs.T("icoil_msgs/msg/VehicleStatus")
        return VS(header=msgs.header(now, self.frame_id("base_link")), speed_mps=ego.speed_mps,
                  steering_angle_rad=ego.steer_rad, gear=VS.GEAR_REVERSE if ego.gear < 0 else VS.GEAR_FORWARD,
                  enabled=True, manual_mode=False, estop=False, faults=0, battery_voltage_v=7.4)

    def _episode_status(self, st, now: int):
        ES = msgs.T("icoil_msgs/msg/EpisodeStatus")
        sc = self.sim.scenario
        return ES(header=msgs.header(now), outcome=OUTCOME_CODES[st.outcome], seed=sc.seed, level=sc.level,
                  frame=self.sim.frame_index, sim_time_s=st.sim_time_s,
                  parking_time_s=st.parking_time_s if st.parking_time_s is not None else float("nan"),
                  position_error_m=st.position_error_m, heading_error_deg=st.heading_error_deg,
                  collision_with=",".join(f"{c.kind}:{c.object_id}" for c in st.collisions))

    def _task(self, now: int):
        sc, lot = self.sim.scenario, self.sim.config.lot
        P2 = msgs.T("geometry_msgs/msg/Pose2D")
        gx, gy, gyaw = sc.goal_pose
        sx = lot.slot_x0_m + (sc.goal_slot + 0.5) * lot.slot_width_m
        sy = lot.slot_y_min_m + lot.slot_depth_m / 2
        return msgs.T("icoil_msgs/msg/ParkingTask")(
            header=msgs.header(now, self.frame_id("odom")), goal=P2(x=gx, y=gy, theta=gyaw),
            slot_center=P2(x=sx, y=sy, theta=math.pi / 2), slot_width_m=lot.slot_width_m,
            slot_depth_m=lot.slot_depth_m, bounds_x_min=lot.floor_x_min_m, bounds_x_max=lot.floor_x_max_m,
            bounds_y_min=lot.floor_y_min_m, bounds_y_max=lot.floor_y_max_m)

    def _diagnostics(self, now: int):
        stats = self.s_cmd.stats()
        level = 0 if not (self.inbox.invalid or stats["malformed"] or self.missed_commands) else 1
        return msgs.diagnostic_array(now, [(level, f"{self.node.name}: commands", "command input", "twin", {
            "received": self.inbox.received, "invalid": self.inbox.invalid, "malformed": stats["malformed"],
            "missed_lockstep_frames": self.missed_commands, "invalid_in_sim": self.sim.invalid_commands,
            **self._latency_fields()})])

    def _latency_fields(self) -> dict:
        """Lockstep: the episode's measured command latency so far (ms), p50 and max."""
        if not self.latencies_ns:
            return {}
        a = np.array(self.latencies_ns) / 1e6
        return {"latency_p50_ms": round(float(np.median(a)), 1), "latency_max_ms": round(float(a.max()), 1)}

    # -- episodes -----------------------------------------------------------------------------
    def run_episode(self, scenario: Scenario, on_frame: Callable[[object], None] | None = None) -> EpisodeRecord:
        """Run one episode to its outcome; returns the episode record."""
        sim, cfg = self.sim, self.config
        status = sim.reset(scenario)
        self.inbox.latest = None
        self.missed_commands = 0
        self.latencies_ns = []  # lockstep: wall time from frame i on the wire to its command
        frame_ns = sim.config.physics.frame_ns
        substeps = sim.config.physics.substeps
        pending: list[tuple[int, DriveCommand]] = []  # (effective sim time ns, command)
        next_wall = time.monotonic()
        last_seen = None
        while status.outcome is None and not self.stop_requested:
            t_i = sim.sim_time_ns
            self.publish_frame(status)
            # the frame is on the wire (odometry last): the latency counts from here. Before, the
            # clock started ahead of the cameras' rendering, so the twin's own render time (30-
            # 60 ms for four TinyRenderer cameras on a loaded 2-core host) was charged to the car
            # as compute latency, and the same controller drove 2-4 frames late on a slow machine
            published = time.perf_counter_ns()
            if cfg.lockstep:
                got = self.inbox.wait_for_stamp(t_i, cfg.command_wait_s, lambda: self.stop_requested)
                if got is None:
                    self.missed_commands += 1
                    self._warn_missed.warning("no command for frame %d (t=%.2f s) within %.1f s; the car keeps its last "
                                "command and brakes after the command timeout", sim.frame_index, t_i / 1e9,
                                cfg.command_wait_s)
                else:
                    measured = max(0, got[2] - published)
                    self.latencies_ns.append(measured)
                    latency = measured if cfg.compute_latency == "measured" else 0
                    pending.append((t_i + latency, got[1]))
            else:
                got = self.inbox.latest
                if got is not None and got is not last_seen:
                    last_seen = got
                    pending.append((t_i, got[1]))
            switch, pending = due_command(pending, t_i, frame_ns, substeps)
            if switch is not None and switch[0] == 0:
                sim.set_command(switch[1])
                switch = None
            status = sim.step(switch)
            if on_frame is not None:
                on_frame(status)
            if not cfg.lockstep:
                next_wall += frame_ns / 1e9
                time.sleep(max(0.0, next_wall - time.monotonic()))
        for _ in range(cfg.final_status_repeats):
            self.p_episode.publish(self._episode_status(status, sim.sim_time_ns), sim.sim_time_ns)
            time.sleep(0.02)
        self.p_diag.publish(self._diagnostics(sim.sim_time_ns), sim.sim_time_ns)
        record = sim.episode_record()
        lat = self._latency_fields()
        if lat:
            record = replace(record, command_latency_ms=(lat["latency_p50_ms"], lat["latency_max_ms"]))
        return record


def camera_info(cam: CameraFrame, stamp: int, frame_id: str):
    """sensor_msgs/CameraInfo of a pinhole camera without distortion."""
    K = np.asarray(cam.K, dtype=np.float64)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return msgs.T("sensor_msgs/msg/CameraInfo")(
        header=msgs.header(stamp, frame_id), height=cam.height, width=cam.width, distortion_model="plumb_bob",
        d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1), p=P.reshape(-1), binning_x=0, binning_y=0,
        roi=msgs.T("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                          do_rectify=False))


def _pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (x, y)
    return T


def _quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    q[3] = (R[k, j] - R[j, k]) / s
    return (q[0], q[1], q[2], q[3])
