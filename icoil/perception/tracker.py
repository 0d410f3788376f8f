"""Multi-object tracking of detections in the odom frame: nearest-neighbour association per
class within a gate, stable integer ids, and a constant-velocity Kalman filter per track
(state x, y, vx, vy in m and m/s). Box yaw (mod pi) and sizes are smoothed exponentially.
Pure core: ``update(now_ns, detections)`` with the frame's stamp; no clocks of its own."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .detector import Detection
from .errors import ConfigError

__all__ = ["TrackerConfig", "Track", "Tracker"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    gate_m: float = 0.25  # association radius around the predicted centre
    accel_noise_mps2: float = 0.3  # white-acceleration process noise (pedestrians walk, cars park)
    measurement_noise_m: float = 0.03
    max_coast_frames: int = 5  # frames a track survives without a detection (reported while coasting)
    min_hits: int = 1  # detections before a track is reported
    yaw_gain: float = 0.3  # exponential smoothing of the box heading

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
    round: bool = field(default=False)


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
        for ti, t in enumerate(self._tracks):
            for di, d in enumerate(detections):
                if d.class_id != t.class_id:
                    continue
                dist = math.hypot(d.x_m - t.x[0], d.y_m - t.x[1])
                if dist <= cfg.gate_m:
                    pairs.append((dist, ti, di))
        pairs.sort()
        used_t, used_d = set(), set()
        R = np.eye(2) * cfg.measurement_noise_m ** 2
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        for _, ti, di in pairs:
            if ti in used_t or di in used_d:
                continue
            used_t.add(ti)
            used_d.add(di)
            t, d = self._tracks[ti], detections[di]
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
        for ti, t in enumerate(self._tracks):
            if ti not in used_t:
                t.misses += 1
        self._tracks = [t for t in self._tracks if t.misses <= cfg.max_coast_frames]
        for di, d in enumerate(detections):
            if di in used_d:
                continue
            P = np.diag([cfg.measurement_noise_m ** 2] * 2 + [0.3 ** 2] * 2)
            self._tracks.append(_State(self._next_id, d.class_id, np.array([d.x_m, d.y_m, 0.0, 0.0]), P,
                                       complex(np.exp(2j * d.yaw_rad)), d.length_m, d.width_m, d.score, stamp_ns=now_ns))
            self._next_id += 1
        return self.tracks()

    def tracks(self) -> list[Track]:
        """The tracks with at least ``min_hits`` detections, newest state."""
        out = []
        for t in self._tracks:
            if t.hits < self.config.min_hits:
                continue
            yaw = 0.5 * math.atan2(t.yaw2.imag, t.yaw2.real)
            out.append(Track(track_id=t.track_id, class_id=t.class_id, x_m=float(t.x[0]), y_m=float(t.x[1]),
                             vx_mps=float(t.x[2]), vy_mps=float(t.x[3]), yaw_rad=yaw, length_m=t.length_m,
                             width_m=t.width_m, score=t.score * (0.8 ** t.misses), hits=t.hits, misses=t.misses,
                             stamp_ns=self._last_ns or 0))
        return out
