"""Small planar geometry helpers (metres, radians, world frame x east / y north)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle", "box_corners", "point_box_distance", "yaw_from_quat"]


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_from_quat(q: tuple[float, float, float, float]) -> float:
    """Yaw (rad, CCW about +z) of an xyzw quaternion."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def box_corners(x_m: float, y_m: float, yaw_rad: float, x_min_m: float, x_max_m: float,
                half_width_m: float) -> np.ndarray:
    """World corners (4, 2) of a box spanning [x_min, x_max] x [-half_width, half_width] in the
    frame at pose (x, y, yaw); order: rear-right, front-right, front-left, rear-left."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    local = np.array([[x_min_m, -half_width_m], [x_max_m, -half_width_m],
                      [x_max_m, half_width_m], [x_min_m, half_width_m]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x_m, y_m])


def point_box_distance(px: float, py: float, x_m: float, y_m: float, yaw_rad: float, x_min_m: float,
                       x_max_m: float, half_width_m: float) -> float:
    """Distance (m) from a point to a box given as in :func:`box_corners` (0 inside)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    dx, dy = px - x_m, py - y_m
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex = max(x_min_m - lx, 0.0, lx - x_max_m)
    ey = max(-half_width_m - ly, 0.0, ly - half_width_m)
    return math.hypot(ex, ey)
