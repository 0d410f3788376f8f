"""g: the ego-centred bird's-eye view, stitched from the surround cameras by inverse
perspective mapping (IPM) onto the ground plane z = 0 of base_link.

Geometry (default :class:`BevConfig`): 160 x 160 px at 0.025 m/px, a 4 m square centred on
the ego footprint's centre (base_link x = 0.18 m, y = 0). Image rows run along base_link -x
(the car's nose points UP, +x is row 0 side), columns along -y (the car's left is on the image
LEFT). The centre of pixel (row r, column c) is the ground point
``x = centre_x + (N/2 - 0.5 - r) * m_per_px``, ``y = centre_y + (N/2 - 0.5 - c) * m_per_px``.
Each ground pixel takes the camera whose optical axis points most nearly toward it (clean seams
on the diagonals). The footprint (not seen by any camera) is painted ``ego_rgb``; ground seen
by no camera is ``unknown_rgb``. Everything above the ground is smeared away from the camera,
as IPM does: the detector (detector.py) works on the camera images instead.

The remap table is built once per calibration; :meth:`BevTransformer.transform` is one
``cv2.remap`` of the four images stacked (well under a millisecond at the default size).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from .calibration import CameraCalibration, RigCalibration, project_points
from .errors import ConfigError, ImageError

__all__ = ["EgoBox", "BevConfig", "BevTransformer", "to_il_input", "self_mask"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class EgoBox:
    """The ego car's body box in base_link (m): what the cameras see of their own car."""

    x_min_m: float = -0.05
    x_max_m: float = 0.41
    y_half_m: float = 0.145
    height_m: float = 0.175

    def contains_xy(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        return ((xy[:, 0] >= self.x_min_m - margin_m) & (xy[:, 0] <= self.x_max_m + margin_m)
                & (np.abs(xy[:, 1]) <= self.y_half_m + margin_m))


@dataclass(frozen=True, kw_only=True)
class BevConfig:
    """BEV size (px, square), resolution (m/px) and centre in base_link (m); colours rgb8."""

    size_px: int = 160
    m_per_px: float = 0.025
    centre_x_m: float = 0.18
    centre_y_m: float = 0.0
    ego: EgoBox = field(default_factory=EgoBox)
    ego_rgb: tuple[int, int, int] = (0, 0, 160)
    unknown_rgb: tuple[int, int, int] = (0, 0, 0)
    il_size_px: int = 64

    def __post_init__(self) -> None:
        if self.size_px < 8 or self.m_per_px <= 0 or self.il_size_px < 8:
            raise ConfigError(f"bad BEV geometry: {self.size_px} px, {self.m_per_px} m/px, IL {self.il_size_px} px")

    @property
    def extent_m(self) -> float:
        return self.size_px * self.m_per_px

    def pixel_of(self, xy_base: np.ndarray) -> np.ndarray:
        """(column, row) pixel coordinates (N x 2, float) of base_link ground points."""
        xy = np.asarray(xy_base, float).reshape(-1, 2)
        half = self.size_px / 2 - 0.5
        return np.stack([half - (xy[:, 1] - self.centre_y_m) / self.m_per_px,
                         half - (xy[:, 0] - self.centre_x_m) / self.m_per_px], axis=1)

    def ground_of(self, col_row: np.ndarray) -> np.ndarray:
        """base_link ground points (N x 2) of (column, row) pixel coordinates."""
        cr = np.asarray(col_row, float).reshape(-1, 2)
        half = self.size_px / 2 - 0.5
        return np.stack([self.centre_x_m + (half - cr[:, 1]) * self.m_per_px,
                         self.centre_y_m + (half - cr[:, 0]) * self.m_per_px], axis=1)


def self_mask(cam: CameraCalibration, ego: EgoBox, margin_px: int = 1) -> np.ndarray:
    """H x W bool: pixels whose ray hits the ego body box (the camera sees its own car)."""
    v, u = np.mgrid[0:cam.height_px, 0:cam.width_px]
    d = cam.rays(u.ravel(), v.ravel())
    o = cam.origin_m
    lo = np.array([ego.x_min_m, -ego.y_half_m, 0.0])
    hi = np.array([ego.x_max_m, ego.y_half_m, ego.height_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin = np.nanmax(np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2)), axis=1)
    tmax = np.nanmin(np.where(np.isnan(t2), np.inf, np.maximum(t1, t2)), axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0)).reshape(cam.height_px, cam.width_px)
    if margin_px > 0:
        hit = cv2.dilate(hit.astype(np.uint8), np.ones((2 * margin_px + 1,) * 2, np.uint8)) > 0
    return hit


class BevTransformer:
    """Stitches the surround images into the BEV. Build once per calibration."""

    def __init__(self, calibration: RigCalibration, config: BevConfig | None = None) -> None:
        self.calibration = calibration
        self.config = cfg = config or BevConfig()
        n = cfg.size_px
        rows, cols = np.mgrid[0:n, 0:n]
        ground = cfg.ground_of(np.stack([cols.ravel(), rows.ravel()], axis=1))
        self._ego_pixels = cfg.ego.contains_xy(ground).reshape(n, n)
        best = np.full(n * n, -np.inf)
        map_x = np.full(n * n, -1.0, np.float32)
        map_y = np.full(n * n, -1.0, np.float32)
        self._heights = [c.height_px for c in calibration.cameras]
        self._width = calibration.cameras[0].width_px
        if any(c.width_px != self._width for c in calibration.cameras):
            raise ConfigError("the BEV stitches cameras of one image width")
        row0 = 0
        p3 = np.concatenate([ground, np.zeros((n * n, 1))], axis=1)
        self.camera_of_pixel = np.full(n * n, -1, np.int8)
        for i, cam in enumerate(calibration.cameras):
            uv, front = project_points(cam, p3)
            W, H = cam.width_px, cam.height_px
            inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
            smask = self_mask(cam, cfg.ego)
            ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
            vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
            inside &= ~smask[vi, ui]
            axis = cam.T_base_cam[:2, 2]
            axis = axis / max(np.linalg.norm(axis), 1e-9)
            rel = ground - cam.origin_m[:2]
            score = (rel @ axis) / np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
            take = inside & (score > best) & ~self._ego_pixels.ravel()
            best[take] = score[take]
            map_x[take] = np.clip(uv[take, 0], 0, W - 1)
            map_y[take] = np.clip(uv[take, 1], 0, H - 1) + row0
            self.camera_of_pixel[take] = i
            row0 += H
        self.camera_of_pixel = self.camera_of_pixel.reshape(n, n)
        self._map1, self._map2 = cv2.convertMaps(map_x.reshape(n, n), map_y.reshape(n, n), cv2.CV_16SC2)
        self._stack = np.zeros((row0, self._width, 3), np.uint8)
        log.debug("BEV remap built: %dx%d px, %.3f m/px, %d cameras", n, n, cfg.m_per_px, len(calibration.cameras))

    def transform(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        """BEV (N x N x 3 uint8 rgb) from ``images`` {camera name: H x W x 3 uint8 rgb}.

        A missing camera leaves its part ``unknown_rgb``; a wrong-sized image raises ImageError."""
        row0 = 0
        for cam, h in zip(self.calibration.cameras, self._heights):
            img = images.get(cam.name)
            if img is None:
                self._stack[row0:row0 + h] = self.config.unknown_rgb
            else:
                if img.shape != (h, self._width, 3) or img.dtype != np.uint8:
                    raise ImageError(f"camera {cam.name}: expected {h}x{self._width}x3 uint8, got "
                                     f"{img.shape} {img.dtype}")
                self._stack[row0:row0 + h] = img
            row0 += h
        bev = cv2.remap(self._stack, self._map1, self._map2, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=self.config.unknown_rgb)
        bev[self._ego_pixels] = self.config.ego_rgb
        return bev

    def to_il_input(self, bev: np.ndarray) -> np.ndarray:
        return to_il_input(bev, self.config.il_size_px)


def to_il_input(bev: np.ndarray, size_px: int = 64) -> np.ndarray:
    """The BEV resized (area averaging) to the IL network's input (icoil.il InputSpec: 64x64 rgb8)."""
    if bev.ndim != 3 or bev.shape[2] != 3:
        raise ImageError(f"BEV must be H x W x 3, got {bev.shape}")
    return cv2.resize(bev, (size_px, size_px), interpolation=cv2.INTER_AREA)
