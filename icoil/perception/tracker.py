"""Multi-object tracking of detections in the odom frame: nearest-neighbour association per
class within a gate, stable integer ids.

Measurement covariance: a detection's depth (along the line of sight from the ego footprint
centre) is uncertain, sigma_r = sigma0 + sigma_r2 * range^2 (one pixel row at this camera
resolution); its bearing much less, sigma_t = sigma_t0 + sigma_t1 * range.

- Moving classes (pedestrians): a constant-velocity Kalman filter per track (state x, y, vx,
  vy in m and m/s) with that covariance.
- Static classes (parked cars, ``TrackerConfig.static_classes``): the odom position of a
  parked car does not move, so every detection is fused into an information-weighted running
  mean (sum of R^-1 and R^-1 z, slow forgetting); views from different directions fix each
  other's depth. The heading (mod pi) is the best-supported orientation: a weighted histogram
  of the detections' headings (5 deg bins, weights 1 / sigma_r^2), its mode refined by the
  circular mean of the neighbouring bins. Velocity is reported 0. Detections marked ``held``
  (the detector re-used this track's pose) keep the track alive without being fused. An
  *established* static track (``static_confirm_hits`` fused detections) fuses a close detection
  only when it agrees with it; a disagreeing close one that overlaps it is absorbed (a misfit of
  that car: neither fused nor a new track), and it coasts ``static_max_coast_frames`` unseen
  unless a track seen now overlaps it (TrackerConfig comments, docs/perception.md).
``predict(now_ns)`` gives the tracks moved to a frame's stamp (the detector's hints).
Pure core: ``update(now_ns, detections)`` with the frame's stamp; no clocks of its own."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .detector import Detection
from .errors import ConfigError
from .metrics import oriented_iou

__all__ = ["TrackerConfig", "Track", "Tracker"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    gate_m: float = 0.25  # association radius around the predicted centre
    accel_noise_mps2: float = 0.5  # white-acceleration process noise (pedestrians walk and turn back)
    measurement_noise_m: float = 0.03
    max_coast_frames: int = 5  # frames a track survives without a detection (reported while coasting)
    # a coasting moving track is reported where it was last seen, its box grown by twice its
    # speed x the time unseen (velocity 0), not extrapolated at constant velocity
    coast_in_place: bool = True
    min_hits: int = 1  # detections before a track is reported
    coast_min_hits: int = 3  # a track with fewer detections is not reported in frames it was missed (noise blobs)
    strong_points: int = 0  # a track born of a detection with fewer silhouette points waits for a 2nd hit (0: off)
    yaw_gain: float = 0.3  # exponential smoothing of the box heading (moving classes)
    static_classes: tuple[str, ...] = ("parked_car",)
    static_forget: float = 0.95  # per view step of travel (0.985 per frame at the bench's 0.3 m/s), on a static track's weights
    # A static track's measurements count (and its old ones are forgotten) by how far the camera
    # moved since its last fused one: views from one standing pose share their error (a car
    # stopped 0.6 m from a parked car saw it 9 cm off for 25 s; per-frame fusion and forgetting
    # walked the track there, and the planner then found its start in collision).
    view_step_m: float = 0.05  # ego travel (m, + view_yaw_m_per_rad x turn) that makes a view new
    view_yaw_m_per_rad: float = 0.3
    view_min_weight: float = 0.0  # a measurement from the same view counts this much (nothing new is seen)
    sigma0_m: float = 0.01  # measurement sigma = sigma0 + sigma_r2 * range^2 (range from the footprint centre)
    sigma_r2_m: float = 0.02
    sigma_t0_m: float = 0.005  # across the line of sight: sigma_t = sigma_t0 + sigma_t1 * range (bearing is precise)
    sigma_t1_m: float = 0.005
    ego_centre_x_m: float = 0.18  # base_link x of the footprint centre (range origin)
    yaw_bins: int = 36  # heading histogram over [0, pi)
    # An established static track (this many fused detections) is a parked car whose pose many
    # views agree on. Close to the car the detector can fit one box across a car's end and the
    # gap beside it, or a partial view 30 deg off (bench easy 1007, hard 1000: the car stopped
    # 1-2 cm from a box 5-9 cm off the truth and never moved again). A detection that
    # disagrees with such a track (centre beyond static_gate_m or heading beyond
    # static_yaw_gate_rad) while the track's evidence outweighs it static_evidence_ratio times
    # (its weight sum against the detection's 1 / sigma^2), and that overlaps the track's box
    # (oriented IoU >= static_absorb_iou), and that was seen from within static_absorb_range_m
    # (where those misfits happen; farther views fuse as before), is taken for a bad view of
    # it: neither fused nor a new track. A track built from far views (little weight) is still
    # corrected by near ones.
    # (A rival pose built from disagreeing views that agree with each other, replacing the
    # track once it outweighed it, was tried: it re-initialised good tracks onto the detector's
    # persistent close-range misfits. docs/perception.md.)
    static_confirm_hits: int = 10
    static_gate_m: float = 0.10
    static_yaw_gate_rad: float = 0.35  # 20 deg
    static_evidence_ratio: float = 3.0
    static_absorb_iou: float = 0.05
    static_absorb_range_m: float = 0.9  # only close views (from the footprint centre) are absorbed
    static_max_coast_frames: int = 100

    def __post_init__(self) -> None:
        if self.gate_m <= 0 or self.measurement_noise_m <= 0 or self.accel_noise_mps2 < 0 or self.max_coast_frames < 0:
            raise ConfigError(f"bad tracker config {self}")


@dataclass(frozen=True, kw_only=True)
class Track:
    """A tracked object in odom: centre (m), velocity (m/s), yaw (rad), size (m), score, counts."""

    track_id: int
    class_id: str
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    yaw_rad: float
    length_m: float
    width_m: float
    score: float
    hits: int
    misses: int
    stamp_ns: int


@dataclass
class _State:
    track_id: int
    class_id: str
    x: np.ndarray  # (4,)
    P: np.ndarray  # (4, 4)
    yaw2: complex  # e^{2 i yaw}: heading mod pi, smoothed
    length_m: float
    width_m: float
    score: float
    hits: int = 1
    misses: int = 0
    stamp_ns: int = 0
    static: bool = False
    first_points: int = 0  # silhouette points of the detection that started the track
    wsum: float = 0.0  # static: accumulated scalar weight (heading histogram scale)
    info: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))  # static: sum of R^-1
    wxy: np.ndarray = field(default_factory=lambda: np.zeros(2))  # static: sum of R^-1 z
    yaw_hist: np.ndarray | None = None  # static: complex per bin, sum of w e^{2 i yaw}
    view: tuple[float, float, float] | None = None  # static: ego pose (odom x, y, yaw) at the last fusion
    seen_xy: tuple[float, float] | None = None  # the position at the last detection


class Tracker:
    """Keeps tracks across frames. Call :meth:`update` once per frame, stamps increasing."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._tracks: list[_State] = []
        self._next_id = 1
        self._last_ns: int | None = None

    def reset(self) -> None:
        self._tracks.clear()
        self._last_ns = None

    def _predict(self, dt: float) -> None:
        q = self.config.accel_noise_mps2 ** 2
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        Q = G @ G.T * q
        for t in self._tracks:
            if not t.static:
                t.x = F @ t.x
                t.P = F @ t.P @ F.T + Q

    def update(self, now_ns: int, detections: Sequence[Detection]) -> list[Track]:
        """Associate ``detections`` (odom frame) at ``now_ns``; returns the reported tracks."""
        cfg = self.config
        if self._last_ns is not None and now_ns < self._last_ns:
            log.warning("tracker: time went back (%d -> %d ns); tracks reset", self._last_ns, now_ns)
            self.reset()
        dt = 0.0 if self._last_ns is None else (now_ns - self._last_ns) / 1e9
        self._last_ns = now_ns
        if dt > 0:
            self._predict(dt)
        pairs = []
        disagree: dict[int, list[tuple[float, int]]] = {}  # detection -> (IoU, established track)
        for ti, t in enumerate(self._tracks):
            for di, d in enumerate(detections):
                if d.class_id != t.class_id:
                    continue
                dist = math.hypot(d.x_m - t.x[0], d.y_m - t.x[1])
                if (self._established(t) and not d.held and dist <= cfg.gate_m + t.length_m
                        and not (dist <= cfg.static_gate_m
                                 and abs(self._yaw_diff(t, d.yaw_rad)) <= cfg.static_yaw_gate_rad)
                        and t.wsum >= cfg.static_evidence_ratio / self._sigma(d) ** 2
                        and self._range(d) <= cfg.static_absorb_range_m):
                    iou = oriented_iou(self._box(t), (d.x_m, d.y_m, d.yaw_rad, d.length_m, d.width_m))
                    if iou >= cfg.static_absorb_iou:
                        disagree.setdefault(di, []).append((iou, ti))
                        continue
                if dist <= cfg.gate_m:
                    pairs.append((dist, ti, di))
        pairs.sort()
        used_t, used_d = set(), set()
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        for _, ti, di in pairs:
            if ti in used_t or di in used_d:
                continue
            used_t.add(ti)
            used_d.add(di)
            t, d = self._tracks[ti], detections[di]
            sigma = self._sigma(d)
            R = self._covariance(d)
            if t.static and d.held:
                pass  # the detector re-used this track's pose: seen, nothing new to fuse
            elif t.static:
                self._fuse_static(t, d, sigma, R)
            else:
                S = H @ t.P @ H.T + R
                K = t.P @ H.T @ np.linalg.inv(S)
                t.x = t.x + K @ (np.array([d.x_m, d.y_m]) - H @ t.x)
                t.P = (np.eye(4) - K @ H) @ t.P
                t.yaw2 = (1 - cfg.yaw_gain) * t.yaw2 + cfg.yaw_gain * np.exp(2j * d.yaw_rad)
            t.length_m, t.width_m = d.length_m, d.width_m
            t.score = 0.7 * t.score + 0.3 * d.score
            t.hits += 1
            t.misses = 0
            t.stamp_ns = now_ns
            t.seen_xy = (float(t.x[0]), float(t.x[1]))
        for di, cands in disagree.items():
            if di in used_d:
                continue
            used_d.add(di)  # a bad view of an established track: no new track
            _, ti = max(cands)
            self._absorb(self._tracks[ti], ti in used_t)
            used_t.add(ti)
        for ti, t in enumerate(self._tracks):
            if ti not in used_t:
                t.misses += 1
        seen = [t for t in self._tracks if t.misses == 0]
        self._tracks = [t for t in self._tracks if t.misses <= cfg.max_coast_frames or (
            t.misses <= cfg.static_max_coast_frames and self._established(t) and not self._duplicate(t, seen))]
        for di, d in enumerate(detections):
            if di in used_d:
                continue
            sigma = self._sigma(d)
            R = self._covariance(d)
            P = np.zeros((4, 4))
            P[:2, :2] = R
            P[2, 2] = P[3, 3] = 0.3 ** 2
            t = _State(self._next_id, d.class_id, np.array([d.x_m, d.y_m, 0.0, 0.0]), P,
                       complex(np.exp(2j * d.yaw_rad)), d.length_m, d.width_m, d.score, stamp_ns=now_ns,
                       static=d.class_id in cfg.static_classes, first_points=d.n_points, seen_xy=(d.x_m, d.y_m))
            if t.static:
                t.yaw_hist = np.zeros(cfg.yaw_bins, complex)
                self._fuse_static(t, d, sigma, R)
            self._tracks.append(t)
            self._next_id += 1
        return self.tracks()

    def _established(self, t: _State) -> bool:
        return t.static and t.hits >= self.config.static_confirm_hits

    def _duplicate(self, t: _State, seen: list[_State]) -> bool:
        """Whether a track detected this frame overlaps ``t``: then ``t`` is a stale copy of an
        object still in view (hard seed 1009: one 8 cm off a car tracked anew coasted on and was
        dragged onto a phantom), not a parked car out of view, and gets no long coast. Only an
        established track evicts it: a new one is as likely a misfit (hard seed 1014: a car
        occluded by a pedestrian for a few frames was replaced by a box 80 deg off from one
        bad view and never came back, and the box closed the goal slot)."""
        box = self._box(t)
        return any(o is not t and o.class_id == t.class_id and self._established(o)
                   and oriented_iou(box, self._box(o)) >= self.config.static_absorb_iou for o in seen)

    @staticmethod
    def _yaw_diff(t: _State, yaw: float) -> float:
        """Heading difference (rad, mod pi) of ``yaw`` from track ``t``'s."""
        return math.remainder(yaw - 0.5 * math.atan2(t.yaw2.imag, t.yaw2.real), math.pi)

    @staticmethod
    def _box(t: _State) -> tuple[float, float, float, float, float]:
        return (float(t.x[0]), float(t.x[1]), 0.5 * math.atan2(t.yaw2.imag, t.yaw2.real), t.length_m, t.width_m)

    @staticmethod
    def _absorb(t: _State, matched: bool) -> None:
        """A detection that disagrees with established track ``t`` but overlaps it: a bad view
        of it, not fused (and no new track). The track was seen."""
        if not matched:
            t.misses = 0
            t.hits += 1

    def _range(self, d: Detection) -> float:
        """A detection's distance (m) from the ego footprint centre."""
        return math.hypot(d.base_x_m - self.config.ego_centre_x_m, d.base_y_m)

    def _sigma(self, d: Detection) -> float:
        """Measurement sigma (m) of a detection from its range to the ego footprint centre."""
        cfg = self.config
        r2 = (d.base_x_m - cfg.ego_centre_x_m) ** 2 + d.base_y_m ** 2
        return cfg.sigma0_m + cfg.sigma_r2_m * r2

    def _covariance(self, d: Detection) -> np.ndarray:
        """Measurement covariance (2 x 2, m^2, odom) of a detection: sigma(range) along the line
        of sight from the footprint centre (depth from a pixel row), the much smaller
        ``sigma_t0 + sigma_t1 * range`` across it (bearing from a pixel column)."""
        cfg = self.config
        rx, ry = d.base_x_m - cfg.ego_centre_x_m, d.base_y_m
        r = math.hypot(rx, ry)
        sr = cfg.sigma0_m + cfg.sigma_r2_m * r * r
        st = cfg.sigma_t0_m + cfg.sigma_t1_m * r
        a = math.atan2(ry, rx) + (d.yaw_rad - d.base_yaw_rad)  # line of sight in odom
        c, s = math.cos(a), math.sin(a)
        U = np.array([[c, -s], [s, c]])
        return U @ np.diag([sr * sr, st * st]) @ U.T

    def _novelty(self, t: _State, view: tuple[float, float, float]) -> float:
        """How new ``view`` (ego pose) is for static track ``t``: 1 for its first measurement
        or after ``view_step_m`` of travel since the last fused one, ``view_min_weight`` at the same pose."""
        cfg = self.config
        if t.view is None or cfg.view_step_m <= 0:
            return 1.0
        moved = math.hypot(view[0] - t.view[0], view[1] - t.view[1]) + cfg.view_yaw_m_per_rad * abs(
            math.remainder(view[2] - t.view[2], 2 * math.pi))
        return min(1.0, max(cfg.view_min_weight, moved / cfg.view_step_m))

    @staticmethod
    def _viewpoint(d: Detection) -> tuple[float, float, float]:
        """The ego pose (odom) a detection was made from: its two frames give it."""
        yaw = d.yaw_rad - d.base_yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        return (d.x_m - (c * d.base_x_m - s * d.base_y_m), d.y_m - (s * d.base_x_m + c * d.base_y_m), yaw)

    def _fuse_static(self, t: _State, d: Detection, sigma: float, R: np.ndarray) -> None:
        """Information-weighted running mean of a static track's position (weights R^-1);
        heading from the histogram mode (scalar weights 1 / sigma^2). Weights, and the
        forgetting of the older ones, scale with the view's novelty (:meth:`_novelty`)."""
        view = self._viewpoint(d)
        nu = self._novelty(t, view)
        t.view = view
        forget = self.config.static_forget ** nu
        t.wsum *= forget
        t.info *= forget
        t.wxy *= forget
        t.yaw_hist *= forget
        w = nu / sigma ** 2
        t.wsum += w
        Ri = nu * np.linalg.inv(R)
        t.info += Ri
        t.wxy += Ri @ np.array([d.x_m, d.y_m])
        xy = np.linalg.solve(t.info, t.wxy)
        t.x = np.array([xy[0], xy[1], 0.0, 0.0])
        nb = len(t.yaw_hist)
        z = np.exp(2j * d.yaw_rad)
        b = int((math.atan2(z.imag, z.real) % (2 * math.pi)) / (2 * math.pi) * nb) % nb
        t.yaw_hist[b] += w * z
        mag = np.abs(t.yaw_hist)
        m = int(np.argmax(mag + 0.5 * (np.roll(mag, 1) + np.roll(mag, -1))))
        t.yaw2 = complex(t.yaw_hist[m] + t.yaw_hist[(m - 1) % nb] + t.yaw_hist[(m + 1) % nb])

    def predict(self, now_ns: int) -> list[Track]:
        """The reported tracks moved to ``now_ns`` (constant velocity), without changing any
        state: the hints for the detector's refinement of the frame at ``now_ns``."""
        dt = 0.0 if self._last_ns is None else max(now_ns - self._last_ns, 0) / 1e9
        return [replace(t, x_m=t.x_m + t.vx_mps * dt, y_m=t.y_m + t.vy_mps * dt, stamp_ns=now_ns)
                for t in self.tracks()]

    def tracks(self) -> list[Track]:
        """The tracks with at least ``min_hits`` detections, newest state; those with fewer
        than ``coast_min_hits`` only while detected (a one-frame noise blob does not coast)."""
        out = []
        for t in self._tracks:
            cfg = self.config
            if (t.hits < cfg.min_hits or (t.misses and t.hits < cfg.coast_min_hits)
                    or (t.hits < 2 and t.first_points < cfg.strong_points)):
                continue
            yaw = 0.5 * math.atan2(t.yaw2.imag, t.yaw2.real)
            x, y, vx, vy, length, width = (float(t.x[0]), float(t.x[1]), float(t.x[2]), float(t.x[3]),
                                           t.length_m, t.width_m)
            if not t.static and t.misses and cfg.coast_in_place and t.seen_xy is not None:
                # unseen (the blind zone in front of the bumper): where it was last seen, grown by
                # how far it could have walked since, not carried on at its old velocity
                # (pedestrians turn back and stop: bench seed 1014, the coasted track walked on
                # 6 cm while the pedestrian turned, and the car hit it)
                grow = 2.0 * math.hypot(vx, vy) * max(0.0, ((self._last_ns or 0) - t.stamp_ns) / 1e9)
                x, y = t.seen_xy
                vx = vy = 0.0
                length, width = length + grow, width + grow
            out.append(Track(track_id=t.track_id, class_id=t.class_id, x_m=x, y_m=y,
                             vx_mps=vx, vy_mps=vy, yaw_rad=yaw, length_m=length,
                             width_m=width, score=t.score * (0.8 ** t.misses), hits=t.hits, misses=t.misses,
                             stamp_ns=self._last_ns or 0))
        return out
