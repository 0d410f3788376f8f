"""Camera calibration of the surround rig and the ray geometry every stage shares.

Conventions (docs/perception.md): base_link = rear-axle midpoint on the ground, x forward,
y left, z up (metres). Camera optical frame as ROS: x right, y down, z forward.
``T_base_cam`` (4x4) maps optical-frame points to base_link. ``K`` is the 3x3 pinhole matrix
in pixel-index coordinates: the centre of pixel (column u, row v) is at (u, v). No distortion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import CalibrationError

__all__ = ["CameraCalibration", "RigCalibration", "Pose2D", "ground_points", "project_points"]


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraCalibration:
    """One camera: name, image size (px), intrinsics ``K`` (3x3) and ``T_base_cam`` (4x4)."""

    name: str
    width_px: int
    height_px: int
    K: np.ndarray
    T_base_cam: np.ndarray

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        T = np.asarray(self.T_base_cam, dtype=np.float64).reshape(4, 4)
        if not (np.isfinite(K).all() and np.isfinite(T).all()):
            raise CalibrationError(f"camera {self.name}: K or T_base_cam is not finite")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9:
            raise CalibrationError(f"camera {self.name}: degenerate K {K.tolist()}")
        if self.width_px < 2 or self.height_px < 2:
            raise CalibrationError(f"camera {self.name}: image size {self.width_px}x{self.height_px}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise CalibrationError(f"camera {self.name}: T_base_cam rotation is not orthonormal")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_base_cam", T)
        object.__setattr__(self, "_ray_matrix", (R @ np.linalg.inv(K)).T)  # pixel (u, v, 1) -> ray, cached

    @property
    def origin_m(self) -> np.ndarray:
        """Camera centre in base_link (m)."""
        return self.T_base_cam[:3, 3]

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unnormalised ray directions in base_link (N x 3) through pixel coordinates (u, v)."""
        M = self.__dict__.get("_ray_matrix")
        if M is None:  # an instance restored without __post_init__ (pickle)
            M = (self.T_base_cam[:3, :3] @ np.linalg.inv(self.K)).T
            object.__setattr__(self, "_ray_matrix", M)
        u, v = np.asarray(u, float), np.asarray(v, float)
        return u[..., None] * M[0] + v[..., None] * M[1] + M[2]

    def same_as(self, other: "CameraCalibration | None") -> bool:
        return (other is not None and other.name == self.name and other.width_px == self.width_px
                and other.height_px == self.height_px and np.allclose(other.K, self.K)
                and np.allclose(other.T_base_cam, self.T_base_cam))


@dataclass(frozen=True, kw_only=True, eq=False)
class RigCalibration:
    """The surround set, in a fixed camera order."""

    cameras: tuple[CameraCalibration, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if not names or len(set(names)) != len(names):
            raise CalibrationError(f"need distinct camera names, got {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def same_as(self, other: "RigCalibration | None") -> bool:
        return (other is not None and len(other.cameras) == len(self.cameras)
                and all(a.same_as(b) for a, b in zip(self.cameras, other.cameras)))


@dataclass(frozen=True)
class Pose2D:
    """A planar pose (x m, y m, yaw rad CCW); used for base_link in odom."""

    x: float
    y: float
    yaw: float

    def to_world(self, xy: np.ndarray) -> np.ndarray:
        """Points (N x 2) in this pose's frame -> parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        xy = np.asarray(xy, float).reshape(-1, 2)
        return np.stack([self.x + c * xy[:, 0] - s * xy[:, 1], self.y + s * xy[:, 0] + c * xy[:, 1]], axis=1)

    def to_local(self, xy: np.ndarray) -> np.ndarray:
        """Points (N x 2) in the parent frame -> this pose's frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(xy, float).reshape(-1, 2) - (self.x, self.y)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def ground_points(cam: CameraCalibration, u: np.ndarray, v: np.ndarray, z_m: float | np.ndarray = 0.0):
    """Where the rays through pixels (u, v) meet the plane z = ``z_m`` (base_link, m).

    Returns (xy N x 2, ok N bool); ``ok`` is False for rays that never reach that plane
    (at or above the horizon for a plane below the camera)."""
    d = cam.rays(u, v)
    o = cam.origin_m
    dz = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.asarray(z_m, float) - o[2]) / dz
    ok = np.isfinite(t) & (t > 0)
    t = np.where(ok, t, 0.0)
    xy = o[:2] + d[:, :2] * t[:, None]
    return xy, ok


def project_points(cam: CameraCalibration, p_base: np.ndarray):
    """Pixel coordinates (N x 2) of base_link points (N x 3) and whether each is in front."""
    T = np.linalg.inv(cam.T_base_cam)
    p = np.asarray(p_base, float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    uv = np.stack([cam.K[0, 0] * p[:, 0] / zs + cam.K[0, 2], cam.K[1, 1] * p[:, 1] / zs + cam.K[1, 2]], axis=1)
    return uv, front
