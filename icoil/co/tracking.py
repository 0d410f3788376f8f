"""Reference generation: progress along a path segment and the MPC's H reference states.

The reference is time-parametrised from the car's projection onto the current segment: the
speed profile ``v*(s) = min(v_max, sqrt(2 a_ref (L - s)))`` brings it to rest at the segment's
end (a cusp or the goal), and ``s_{k+1} = s_k + v*(s_k) dt`` gives H points clamped at L.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from icoil.co.planner import PathSegment

__all__ = ["TrackingConfig", "project", "reference", "remaining_m"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackingConfig:
    fwd_speed_mps: float = 0.30
    rev_speed_mps: float = 0.22
    stop_decel_mps2: float = 0.25
    window: int = 60               # waypoints searched ahead of the last projection


def project(seg: PathSegment, x: float, y: float, last: int = 0, window: int = 60) -> int:
    """Index of the segment waypoint nearest (x, y), searched in [last - 5, last + window]."""
    lo, hi = max(0, last - 5), min(len(seg.s), last + window + 1)
    d = np.hypot(seg.xy_yaw[lo:hi, 0] - x, seg.xy_yaw[lo:hi, 1] - y)
    return lo + int(np.argmin(d))


def remaining_m(seg: PathSegment, x: float, y: float) -> float:
    """Signed distance (m) still to go to the segment's end, along its end tangent."""
    ex, ey, eyaw = seg.xy_yaw[-1]
    along = (ex - x) * math.cos(eyaw) + (ey - y) * math.sin(eyaw)
    return seg.direction * along


def reference(seg: PathSegment, idx: int, horizon: int, dt_s: float,
              cfg: TrackingConfig = TrackingConfig()) -> np.ndarray:
    """(H, 5) rows (x*, y*, cos yaw*, sin yaw*, v*) for steps 1..H from waypoint ``idx``."""
    L = seg.length_m
    vmax = cfg.fwd_speed_mps if seg.direction > 0 else cfg.rev_speed_mps
    s = float(seg.s[idx])
    out = np.zeros((horizon, 5))
    for k in range(horizon):
        v = min(vmax, math.sqrt(max(0.0, 2.0 * cfg.stop_decel_mps2 * (L - s))))
        s = min(L, s + v * dt_s)
        out[k, 4] = seg.direction * min(vmax, math.sqrt(max(0.0, 2.0 * cfg.stop_decel_mps2 * (L - s))))
        out[k, 0] = np.interp(s, seg.s, seg.xy_yaw[:, 0])
        out[k, 1] = np.interp(s, seg.s, seg.xy_yaw[:, 1])
        yaw = np.interp(s, seg.s, seg.xy_yaw[:, 2])
        out[k, 2], out[k, 3] = math.cos(yaw), math.sin(yaw)
    return out
