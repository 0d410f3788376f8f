"""Geometry of the CO package: poses, obstacle boxes, lot bounds and the car footprint.

Frame: world/odom (x east, y north, yaw CCW from +x), metres and radians. The vehicle reference
point ``base_link`` is the rear-axle midpoint. The car footprint is a rectangle in base_link
coordinates, ``REAR_OVERHANG_M`` behind the rear axle and ``LENGTH_M - REAR_OVERHANG_M`` ahead.
For the obstacle constraints it is covered by ``n_circles`` equal circles along its axis; for
the walls the rectangle's four corners are used (exact for a rectangular lot).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from icoil.co.errors import InvalidBoxError, InvalidPoseError, ConfigError

__all__ = ["Pose2D", "Box", "LotBounds", "Footprint", "box_distance", "footprint_clearance",
           "wall_clearance", "boxes_to_rows", "DYNAMIC_KINDS"]

#: Box kinds that move on their own, even while one stands still (a waiting pedestrian).
DYNAMIC_KINDS = frozenset({"pedestrian", "cyclist", "vehicle_moving"})


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Pose2D:
    """A planar pose in the odom frame: position (m) and yaw (rad, CCW from +x)."""

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        if not _finite(self.x, self.y, self.yaw):
            raise InvalidPoseError(f"pose has a non-finite field: {self}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Box:
    """An obstacle: an oriented rectangle with a constant-velocity motion model.

    ``x, y`` centre (m), ``yaw`` (rad) of the ``length_m`` axis, ``width_m`` across it,
    ``vx, vy`` (m/s) world-frame velocity, ``kind`` a free label, ``id`` a tracker id.
    Raises :class:`InvalidBoxError` on NaN/inf fields or a non-positive size.
    """

    x: float
    y: float
    yaw: float
    length_m: float
    width_m: float
    vx: float = 0.0
    vy: float = 0.0
    kind: str = "unknown"
    id: int = -1

    def __post_init__(self) -> None:
        fields = (self.x, self.y, self.yaw, self.length_m, self.width_m, self.vx, self.vy)
        try:
            ok = _finite(*fields)
        except (TypeError, ValueError) as exc:
            raise InvalidBoxError(f"box {self.id} has a non-numeric field: {fields}") from exc
        if not ok:
            raise InvalidBoxError(f"box {self.id} ({self.kind}) has a non-finite field: {fields}")
        if self.length_m <= 0.0 or self.width_m <= 0.0:
            raise InvalidBoxError(
                f"box {self.id} ({self.kind}) has a non-positive size "
                f"{self.length_m} x {self.width_m} m")

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx, self.vy)

    def at(self, t_s: float) -> "Box":
        """The box predicted ``t_s`` seconds ahead at constant velocity."""
        return dataclasses.replace(self, x=self.x + self.vx * t_s, y=self.y + self.vy * t_s)

    def as_row(self) -> np.ndarray:
        """``[x, y, cos yaw, sin yaw, half length, half width, vx, vy]``, the MPC's layout."""
        return np.array([self.x, self.y, math.cos(self.yaw), math.sin(self.yaw),
                         0.5 * self.length_m, 0.5 * self.width_m, self.vx, self.vy])


@dataclasses.dataclass(frozen=True, kw_only=True)
class LotBounds:
    """The walls: free space is the rectangle ``[x_min, x_max] x [y_min, y_max]`` (m)."""

    x_min: float = -2.5
    x_max: float = 2.5
    y_min: float = -0.8
    y_max: float = 1.8

    def __post_init__(self) -> None:
        if not _finite(self.x_min, self.x_max, self.y_min, self.y_max):
            raise ConfigError(f"lot bounds not finite: {self}")
        if self.x_min >= self.x_max or self.y_min >= self.y_max:
            raise ConfigError(f"lot bounds empty: {self}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Footprint:
    """The car's rectangle in base_link coordinates and its covering circles.

    ``REAR_OVERHANG_M`` is measured from the rear axle backwards to the rear bumper.
    """

    LENGTH_M: float = 0.46
    WIDTH_M: float = 0.29
    REAR_OVERHANG_M: float = 0.05  # measured on the twin's racecar (docs/twin.md)
    WHEELBASE_M: float = 0.325
    n_circles: int = 3

    def __post_init__(self) -> None:
        if self.n_circles < 1 or self.LENGTH_M <= 0 or self.WIDTH_M <= 0:
            raise ConfigError(f"bad footprint: {self}")

    @property
    def centre_offset_m(self) -> float:
        """Distance from base_link forward to the rectangle's centre."""
        return 0.5 * self.LENGTH_M - self.REAR_OVERHANG_M

    @property
    def circle_offsets_m(self) -> np.ndarray:
        """Forward offsets (m, base_link x) of the covering circle centres."""
        step = self.LENGTH_M / self.n_circles
        return (self.centre_offset_m - 0.5 * self.LENGTH_M
                + step * (np.arange(self.n_circles) + 0.5))

    @property
    def circle_radius_m(self) -> float:
        """Radius that makes the circles cover the rectangle exactly at its corners."""
        half_step = 0.5 * self.LENGTH_M / self.n_circles
        return math.hypot(half_step, 0.5 * self.WIDTH_M)

    @property
    def corners_m(self) -> np.ndarray:
        """(4, 2) corners in base_link coordinates: rear-right, rear-left, front-left, front-right."""
        r, f, w = -self.REAR_OVERHANG_M, self.LENGTH_M - self.REAR_OVERHANG_M, 0.5 * self.WIDTH_M
        return np.array([[r, -w], [r, w], [f, w], [f, -w]])

    def circles_world(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Circle centres for poses of any shape S: returns S + (n_circles, 2)."""
        x, y, yaw = np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float)
        off = self.circle_offsets_m
        cx = x[..., None] + np.cos(yaw)[..., None] * off
        cy = y[..., None] + np.sin(yaw)[..., None] * off
        return np.stack([cx, cy], axis=-1)

    def corners_world(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Corners for poses of any shape S: returns S + (4, 2)."""
        x, y, yaw = np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float)
        c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
        ax, ay = self.corners_m[:, 0], self.corners_m[:, 1]
        return np.stack([x[..., None] + c * ax - s * ay, y[..., None] + s * ax + c * ay], axis=-1)


def box_distance(px: np.ndarray, py: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Euclidean distance (m) from points to boxes (0 inside).

    ``px, py`` shape S, ``rows`` (K, 8) in :meth:`Box.as_row` layout; returns S + (K,).
    """
    px, py = np.asarray(px, float)[..., None], np.asarray(py, float)[..., None]
    return _offset_distance(px - rows[:, 0], py - rows[:, 1], rows)


def _offset_distance(dx: np.ndarray, dy: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Distance to each box of points given by their offsets (..., K) from the box centres."""
    u = rows[:, 2] * dx + rows[:, 3] * dy
    v = -rows[:, 3] * dx + rows[:, 2] * dy
    return np.hypot(np.maximum(np.abs(u) - rows[:, 4], 0.0), np.maximum(np.abs(v) - rows[:, 5], 0.0))


def footprint_clearance(fp: Footprint, x, y, yaw, rows: np.ndarray) -> np.ndarray:
    """Smallest (circle distance - circle radius) over circles and boxes, per pose (m).

    Negative means a covering circle overlaps a box. ``inf`` when there are no boxes.
    """
    x = np.asarray(x, float)
    if len(rows) == 0:
        return np.full(x.shape, np.inf)
    c = fp.circles_world(x, y, yaw)
    d = box_distance(c[..., 0], c[..., 1], rows)
    return d.min(axis=(-1, -2)) - fp.circle_radius_m


def moving_footprint_clearance(fp: Footprint, x, y, yaw, t_s, rows: np.ndarray) -> np.ndarray:
    """Per pose: smallest (circle distance - circle radius) to the boxes moved to time ``t_s``
    at their constant velocity (rows 6:8); ``x, y, yaw, t_s`` shape (S,). ``inf`` with no boxes."""
    x = np.asarray(x, float)
    if len(rows) == 0:
        return np.full(x.shape, np.inf)
    t = np.asarray(t_s, float)
    c = fp.circles_world(x, y, yaw)                                      # (S, n, 2)
    bx = rows[None, :, 0] + t[:, None] * rows[None, :, 6]               # (S, K)
    by = rows[None, :, 1] + t[:, None] * rows[None, :, 7]
    d = _offset_distance(c[:, :, None, 0] - bx[:, None, :], c[:, :, None, 1] - by[:, None, :], rows)  # (S, n, K)
    return d.min(axis=(1, 2)) - fp.circle_radius_m


def wall_clearance(fp: Footprint, x, y, yaw, lot: LotBounds) -> np.ndarray:
    """Smallest distance (m) of any footprint corner inside the lot rectangle, per pose."""
    c = fp.corners_world(x, y, yaw)
    m = np.minimum.reduce([c[..., 0] - lot.x_min, lot.x_max - c[..., 0],
                           c[..., 1] - lot.y_min, lot.y_max - c[..., 1]])
    return m.min(axis=-1)


def boxes_to_rows(boxes) -> np.ndarray:
    """Stack boxes into a (K, 8) array (K may be 0)."""
    if not boxes:
        return np.zeros((0, 8))
    return np.stack([b.as_row() for b in boxes])
