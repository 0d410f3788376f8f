"""Box fits of h from silhouette points (base_link, m): the known-size rectangle of a parked
car by search-based L-shape fitting, the known-radius circle of a pedestrian by Gauss-Newton.
Pure functions; see docs/perception.md (h, step 4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ObjectPrior", "fit_box", "fit_circle", "wrap_angle"]


@dataclass(frozen=True, kw_only=True)
class ObjectPrior:
    """Known size of a class (m): footprint length x width, height; ``round`` = a cylinder."""

    class_id: str
    length_m: float
    width_m: float
    height_m: float
    round: bool = False


_ANGLES = np.radians(np.arange(0.0, 90.0, 1.0))


def _l_shape_yaw(p: np.ndarray, weight: np.ndarray) -> float:
    """Heading (rad, mod pi/2) of the rectangle whose edges the points hug best (closeness
    criterion of search-based L-shape fitting, 1 degree steps), points weighted."""
    e1 = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=1)  # A x 2
    c1 = e1 @ p.T  # A x N
    c2 = np.stack([-e1[:, 1], e1[:, 0]], axis=1) @ p.T
    d1 = np.minimum(c1.max(axis=1, keepdims=True) - c1, c1 - c1.min(axis=1, keepdims=True))
    d2 = np.minimum(c2.max(axis=1, keepdims=True) - c2, c2 - c2.min(axis=1, keepdims=True))
    score = (weight / np.maximum(np.minimum(d1, d2), 0.01)).sum(axis=1)
    return float(_ANGLES[int(np.argmax(score))])


def wrap_angle(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return float((a + math.pi) % (2 * math.pi) - math.pi)


def fit_circle(p: np.ndarray, eye: np.ndarray, prior: ObjectPrior):
    """Centre of a circle of the known radius through the contact points (Gauss-Newton)."""
    r = prior.width_m / 2
    m = p.mean(axis=0)
    d = m - eye
    d /= max(np.linalg.norm(d), 1e-9)
    c = m + d * r * 0.6
    for _ in range(6):
        diff = p - c
        dist = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)
        res = dist - r
        J = -diff / dist[:, None]
        A, b = J.T @ J, -(J.T @ res)  # normal equations of the 2-parameter least squares
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if abs(det) < 1e-12:
            break
        step = np.array([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det
        c = c + step
        if math.hypot(step[0], step[1]) < 1e-5:
            break
    if np.linalg.norm(c - m) > 3 * r:  # degenerate: fall back to the push-back estimate
        c = m + d * r * 0.6
    return float(c[0]), float(c[1]), 0.0, prior.length_m, prior.width_m


def fit_box(bottom: np.ndarray, top: np.ndarray, eye: np.ndarray, prior: ObjectPrior):
    """Box of the known size from contact points (z = 0) and top-face points (see module doc)."""
    allp = np.concatenate([bottom, top]) if len(top) else bottom
    src = bottom if len(bottom) >= 5 and np.ptp(bottom, axis=0).max() >= 0.08 else allp
    w = 1.0 / np.maximum(np.sum((src - eye) ** 2, axis=1), 0.04)  # range error grows ~ distance^2
    a = _l_shape_yaw(src, w)
    e1 = np.array([math.cos(a), math.sin(a)])
    e2 = np.array([-e1[1], e1[0]])
    ext1, ext2 = np.ptp(allp @ e1), np.ptp(allp @ e2)
    ax_len, ax_wid = (e1, e2) if ext1 >= ext2 else (e2, e1)
    centre = np.zeros(2)
    for axis, size in ((ax_len, prior.length_m), (ax_wid, prior.width_m)):
        pb, pa, pc = bottom @ axis, allp @ axis, float(eye @ axis)
        lo_b, hi_b = float(pb.min()), float(pb.max())
        lo_a, hi_a = float(pa.min()), float(pa.max())
        c = (lo_a + hi_a) / 2
        for _ in range(3):
            if pc > c + size / 2:
                c = hi_b - size / 2
            elif pc < c - size / 2:
                c = lo_b + size / 2
            else:
                c = (lo_b + hi_b) / 2 if hi_b - lo_b > 0.8 * size else (lo_a + hi_a) / 2
        centre += c * axis
    yaw = math.atan2(ax_len[1], ax_len[0])
    if yaw > math.pi / 2:
        yaw -= math.pi
    elif yaw <= -math.pi / 2:
        yaw += math.pi
    return float(centre[0]), float(centre[1]), yaw, prior.length_m, prior.width_m
