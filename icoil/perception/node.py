"""The perception node: g and h on the key space (`icoil perceive`).

Subscribes ``<ns>/camera/<name>/image_raw`` and ``camera_info`` for the surround cameras,
``/tf_static`` (base_link -> each image's optical frame) and ``<ns>/odom``. Images are grouped
by header stamp (every one is kept: in lockstep every frame matters); a frame is processed when
all cameras of its stamp are in (or, should a camera be dead, with those present once
``max_pending_frames`` newer stamps wait). The ego pose is the odometry of that stamp (waited for
up to ``odom_wait_s``; else the nearest within ``odom_tolerance_ns``). Publishes, stamped with
the frame's stamp: ``<ns>/bev/image`` (rgb8), ``<ns>/perception/detections`` (tracks in
``<prefix>/odom``) and ``<ns>/perception/markers``; counters on ``/diagnostics``.
Bad input (malformed or wrong-sized images, no calibration yet, no odometry) is counted and
logged, never raised out of the loop.

A new episode (stamps more than ``EPISODE_GAP_NS`` back, as when the twin runs several episodes
in one process) resets the node: the tracker, the images still pending and the odometry of the
last episode, whose stamps repeat the new one's (its pose at t = 0.05 s is not this episode's).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from keyspace import msgs, topics
from keyspace.keys import SENSOR_QOS
from keyspace.node import Node
from keyspace.ratelimit import RateLimitedLog

from . import costkernel
from .bev import BevConfig, BevTransformer
from .calibration import CameraCalibration, Pose2D, RigCalibration
from .detector import DetectorConfig, ObstacleDetector
from .errors import PerceptionError
from .messages import camera_intrinsics, detections_msg, markers_msg, transform_matrix
from .tracker import Tracker, TrackerConfig

__all__ = ["PerceptionNodeConfig", "PerceptionNode"]

log = logging.getLogger(__name__)

#: Stamps this far back start a new episode (the controller node uses the same 1 s rule).
EPISODE_GAP_NS = 1_000_000_000


@dataclass(frozen=True, kw_only=True)
class PerceptionNodeConfig:
    namespace: str = topics.TWIN_NS
    cameras: tuple[str, ...] = topics.CAMERAS
    max_pending_frames: int = 4
    odom_wait_s: float = 0.25
    odom_tolerance_ns: int = 100_000_000
    diagnostics_period_s: float = 1.0
    bev: BevConfig = field(default_factory=BevConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)


class PerceptionNode:
    """Runs g and h on a key-space :class:`Node`; a worker thread does the processing."""

    def __init__(self, node: Node, config: PerceptionNodeConfig | None = None) -> None:
        self.node = node
        self.config = cfg = config or PerceptionNodeConfig()
        t0 = time.perf_counter()
        costkernel.warm_up()  # before any frame: compiling takes ~7 s once per machine, loading the cache ~0.2 s
        log.info("refinement kernel ready in %.2f s", time.perf_counter() - t0)
        ns = cfg.namespace
        self._prefix = ns.strip("/").replace("/", "_")
        self._lock = threading.Condition()
        self._pending: dict[int, dict[str, np.ndarray]] = {}
        self._ready: deque[int] = deque()
        self._odom: deque[tuple[int, Pose2D]] = deque(maxlen=400)
        self._intrinsics: dict[str, tuple[np.ndarray, int, int]] = {}
        self._optical: dict[str, str] = {}
        self._extrinsics: dict[str, np.ndarray] = {}
        self.calibration: RigCalibration | None = None
        self._bev: BevTransformer | None = None
        self._det: ObstacleDetector | None = None
        self.tracker = Tracker(cfg.tracker)
        self.counts = {k: 0 for k in ("frames", "published_detections", "bad_images", "bad_calibration",
                                      "no_calibration", "no_odom", "incomplete_frames", "dropped_frames", "errors",
                                      "episode_resets")}
        self._last_frame_ns: int | None = None
        self.latency_ms: deque[float] = deque(maxlen=200)
        self._warn = RateLimitedLog(log, 2.0)
        self._stop = threading.Event()
        pub = node.create_publisher
        self.p_bev = pub(topics.BEV_IMAGE.resolve(ns), topics.BEV_IMAGE.typename, SENSOR_QOS)
        self.p_det = pub(topics.DETECTIONS.resolve(ns), topics.DETECTIONS.typename)
        self.p_markers = pub(topics.MARKERS.resolve(ns), topics.MARKERS.typename)
        self.p_diag = pub(topics.DIAGNOSTICS.resolve(ns), topics.DIAGNOSTICS.typename)
        self.subs = []
        for cam in cfg.cameras:
            self.subs.append(node.create_subscription(topics.CAMERA_IMAGE.resolve(ns, cam), topics.CAMERA_IMAGE.typename,
                                                      lambda m, i, c=cam: self._on_image(c, m), qos=SENSOR_QOS))
            self.subs.append(node.create_subscription(topics.CAMERA_INFO.resolve(ns, cam), topics.CAMERA_INFO.typename,
                                                      lambda m, i, c=cam: self._on_info(c, m), qos=SENSOR_QOS))
        self.subs.append(node.create_subscription(topics.TF_STATIC.resolve(ns), topics.TF_STATIC.typename, self._on_tf))
        self.subs.append(node.create_subscription(topics.ODOM.resolve(ns), topics.ODOM.typename, self._on_odom))
        self._thread = threading.Thread(target=self._run, name="perceive", daemon=True)
        self._thread.start()

    def frame_id(self, name: str) -> str:
        return f"{self._prefix}/{name}" if self._prefix else name

    # -- inputs (Zenoh threads) ---------------------------------------------------------------
    def _on_image(self, cam: str, msg) -> None:
        stamp = msgs.stamp_ns(msg.header)
        try:
            img = msgs.image_array(msg)
            if msg.encoding == "bgr8":
                img = np.ascontiguousarray(img[..., ::-1])
            elif msg.encoding != "rgb8":
                raise ValueError(f"encoding {msg.encoding!r}, want rgb8 or bgr8")
        except ValueError as exc:
            self._bad("bad_images", f"camera {cam}: {exc}")
            return
        with self._lock:
            self._optical.setdefault(cam, msg.header.frame_id)
            old = [s for s in self._pending if s > stamp + EPISODE_GAP_NS]  # a new episode began
            if old:
                for s in old:
                    del self._pending[s]
                self._ready = deque(s for s in self._ready if s not in old)
            frame = self._pending.setdefault(stamp, {})
            frame[cam] = img
            if len(frame) == len(self.config.cameras):
                self._ready.append(stamp)
            elif len(self._pending) > self.config.max_pending_frames:
                oldest = min(self._pending)
                if oldest not in self._ready:
                    self._ready.append(oldest)
            self._lock.notify_all()

    def _on_info(self, cam: str, msg) -> None:
        try:
            K, w, h = camera_intrinsics(msg)
        except ValueError as exc:
            self._bad("bad_calibration", f"camera_info {cam}: {exc}")
            return
        with self._lock:
            self._intrinsics[cam] = (K, w, h)

    def _on_tf(self, msg, info) -> None:
        with self._lock:
            for t in msg.transforms:
                try:
                    self._extrinsics[t.child_frame_id] = transform_matrix(t.transform)
                except ValueError as exc:
                    self._bad("bad_calibration", f"tf {t.child_frame_id}: {exc}")

    def _on_odom(self, msg, info) -> None:
        x, y, yaw, _, _ = msgs.odometry_state(msg)
        if not all(np.isfinite((x, y, yaw))):
            self._bad("no_odom", "odometry with NaN/inf")
            return
        stamp = msgs.stamp_ns(msg.header)
        with self._lock:
            if self._odom and stamp < self._odom[-1][0] - EPISODE_GAP_NS:
                self._odom.clear()   # a new episode: the old poses' stamps repeat the new ones
            self._odom.append((stamp, Pose2D(x, y, yaw)))
            self._lock.notify_all()

    def _bad(self, what: str, reason: str) -> None:
        self.counts[what] += 1
        self._warn.warning("perceive: %s (%s: %d so far)", reason, what, self.counts[what])

    # -- processing (worker thread) -----------------------------------------------------------
    def _run(self) -> None:
        next_diag = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                self._lock.wait_for(lambda: self._ready or self._stop.is_set(), timeout=0.1)
                stamp = self._ready.popleft() if self._ready else None
                images = self._pending.pop(stamp, None) if stamp is not None else None
                if stamp is not None:  # older incomplete frames will never complete now
                    for s in [s for s in self._pending if s < stamp]:
                        self._pending.pop(s)
                        self.counts["dropped_frames"] += 1
            if images:
                try:
                    self.process(stamp, images)
                except Exception as exc:  # noqa: BLE001 - the loop must survive anything
                    self._bad("errors", f"frame {stamp}: {type(exc).__name__}: {exc}")
            if time.monotonic() >= next_diag:
                next_diag = time.monotonic() + self.config.diagnostics_period_s
                self.publish_diagnostics(stamp or 0)

    def _calibrate(self) -> bool:
        with self._lock:
            cams = []
            for name in self.config.cameras:
                intr, frame = self._intrinsics.get(name), self._optical.get(name)
                T = self._extrinsics.get(frame) if frame else None
                if intr is None or T is None:
                    return self._bev is not None
                cams.append((name, intr, T))
        try:
            rig = RigCalibration(cameras=tuple(CameraCalibration(name=n, width_px=w, height_px=h, K=K, T_base_cam=T)
                                               for n, (K, w, h), T in cams))
        except PerceptionError as exc:
            self._bad("bad_calibration", str(exc))
            return self._bev is not None
        if not rig.same_as(self.calibration):
            log.info("perceive: calibration of %s (re)built", ", ".join(rig.names))
            self._bev = BevTransformer(rig, self.config.bev)
            self._det = ObstacleDetector(rig, self.config.detector)
            self.calibration = rig
        return True

    def _new_episode(self, stamp: int) -> None:
        """Frames went back in time: forget the last episode's tracks, and its odometry unless
        the new episode's has already replaced it."""
        self.counts["episode_resets"] += 1
        log.info("perceive: frame stamps went back in time (a new episode): tracker reset")
        self.tracker.reset()
        with self._lock:
            if self._odom and self._odom[-1][0] > stamp + EPISODE_GAP_NS:
                self._odom.clear()

    def _pose_at(self, stamp: int) -> Pose2D | None:
        deadline = time.monotonic() + self.config.odom_wait_s
        with self._lock:
            self._lock.wait_for(lambda: any(s >= stamp for s, _ in self._odom) or self._stop.is_set(),
                                timeout=max(0.0, deadline - time.monotonic()))
            best = min(self._odom, key=lambda sp: abs(sp[0] - stamp), default=None)
        if best is None or abs(best[0] - stamp) > self.config.odom_tolerance_ns:
            return None
        return best[1]

    def process(self, stamp: int, images: dict[str, np.ndarray]) -> None:
        """g and h on one frame and publish the results."""
        if len(images) < len(self.config.cameras):
            self.counts["incomplete_frames"] += 1
        if not self._calibrate():
            self._bad("no_calibration", f"frame {stamp} before camera_info and /tf_static of every camera")
            return
        assert self._bev is not None and self._det is not None
        t0 = time.perf_counter()
        cal = {c.name: c for c in self.calibration.cameras}
        good = {}
        for name, img in images.items():
            c = cal.get(name)
            if c is None or img.shape != (c.height_px, c.width_px, 3):
                self._bad("bad_images", f"camera {name}: image {img.shape} does not match its calibration")
                continue
            good[name] = img
        if self._last_frame_ns is not None and stamp < self._last_frame_ns - EPISODE_GAP_NS:
            self._new_episode(stamp)
        self._last_frame_ns = stamp
        bev = self._bev.transform(good)
        self.p_bev.publish(msgs.image(bev, stamp, self.frame_id("base_link"), "rgb8"), stamp)
        pose = self._pose_at(stamp)
        if pose is None:
            self._bad("no_odom", f"no odometry near frame {stamp}: detections skipped")
            return
        # the tracker's predictions seed (or, for settled parked cars, stand in for) the refinement
        tracks = self.tracker.update(stamp, self._det.detect(good, pose, self.tracker.predict(stamp)))
        self.latency_ms.append((time.perf_counter() - t0) * 1e3)
        odom = self.frame_id("odom")
        self.p_det.publish(detections_msg(stamp, odom, tracks), stamp)
        self.p_markers.publish(markers_msg(stamp, odom, tracks), stamp)
        self.counts["frames"] += 1
        self.counts["published_detections"] += len(tracks)

    def publish_diagnostics(self, stamp: int) -> None:
        c = dict(self.counts)
        for s in self.subs:
            c["malformed"] = c.get("malformed", 0) + s.stats()["malformed"]
        bad = sum(v for k, v in c.items() if k not in ("frames", "published_detections"))
        lat = np.array(self.latency_ms) if self.latency_ms else np.zeros(1)
        c["latency_p50_ms"] = f"{np.median(lat):.2f}"
        c["calibrated"] = self.calibration is not None
        self.p_diag.publish(msgs.diagnostic_array(stamp, [(1 if bad else 0, f"{self.node.name}: perception",
                                                           "input health and counters", "perception", c)]), stamp)

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            self._lock.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def __enter__(self) -> "PerceptionNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
