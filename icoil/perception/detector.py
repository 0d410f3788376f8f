"""h: oriented obstacle boxes from the surround images.

Method (docs/perception.md):
1. Colour classes per camera (colours.py): red = parked car, yellow = pedestrian; the pixels
   that show the ego car itself (rays that hit its body box) are masked out.
2. Silhouette edges per image column: an object pixel whose lower neighbour is background is a
   ground-contact point (the object's near bottom edge, z = 0); one whose upper neighbour is
   background lies on the far edge of the object's top face (z = the class's known height).
   Each is cast through the pixel boundary (v +- 0.5) onto its plane: metric points in base_link.
   The contact points are accurate (the camera is 0.22 m above them); the top points constrain
   the far side and the sides, with less depth precision.
3. The points of all four cameras are clustered per class on a 2.5 cm grid.
4. Each cluster gets a box of the class's known size: yaw from the minimum-area rectangle of
   the contact points; along each box axis the centre sits half a size behind the face the
   camera sees (contact points), or midway between the side limits when the camera looks along
   that face. Pedestrians: a circle of the known radius fitted to the contact points.
5. Each fit is refined against the class masks by silhouette matching (refine.py).
Pure core: images and the ego pose in, detections out.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from .bev import EgoBox, self_mask
from .calibration import CameraCalibration, Pose2D, RigCalibration, ground_points, project_points
from .colours import ColourRules, classify
from .errors import ImageError
from .refine import RefineConfig, SilhouetteRefiner

__all__ = ["ObjectPrior", "DetectorConfig", "Detection", "ObstacleDetector", "PARKED_CAR", "PEDESTRIAN"]

log = logging.getLogger(__name__)

PARKED_CAR, PEDESTRIAN = "parked_car", "pedestrian"
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass(frozen=True, kw_only=True)
class ObjectPrior:
    """Known size of a class (m): footprint length x width, height; ``round`` = a cylinder."""

    class_id: str
    length_m: float
    width_m: float
    height_m: float
    round: bool = False


@dataclass(frozen=True, kw_only=True)
class DetectorConfig:
    colours: ColourRules = field(default_factory=ColourRules)
    ego: EgoBox = field(default_factory=EgoBox)
    parked_car: ObjectPrior = field(default_factory=lambda: ObjectPrior(
        class_id=PARKED_CAR, length_m=0.46, width_m=0.29, height_m=0.12))
    pedestrian: ObjectPrior = field(default_factory=lambda: ObjectPrior(
        class_id=PEDESTRIAN, length_m=0.12, width_m=0.12, height_m=0.18, round=True))
    max_range_m: float = 3.5  # points farther from base_link are dropped
    cell_m: float = 0.025  # clustering grid
    gap_m: float = 0.10  # contact points closer than this join one cluster
    min_points: int = 4  # contact points a cluster needs (8 halves the hard FPs but costs normal recall)
    top_margin_m: float = 0.02  # top points are used only when the camera is this much above the top
    edge_angle_deg: float = 60.0  # silhouette normals within this of the world's down (up) are contact (top) edges
    min_blob_px: int = 6  # colour blobs smaller than this (image noise) are dropped
    refine: RefineConfig = field(default_factory=RefineConfig)  # silhouette refinement (refine.py)


@dataclass(frozen=True, kw_only=True)
class Detection:
    """One oriented box. Centre (m) and yaw (rad) in odom and in base_link; length along yaw,
    width across (m); score in [0, 1]; ``n_points`` silhouette points that support it."""

    class_id: str
    score: float
    x_m: float
    y_m: float
    yaw_rad: float
    base_x_m: float
    base_y_m: float
    base_yaw_rad: float
    length_m: float
    width_m: float
    n_points: int = 0


@dataclass
class _CameraTables:
    cam: CameraCalibration
    self_mask: np.ndarray  # H x W bool
    down: np.ndarray  # H x W x 2: unit image direction of the world's -z at each pixel


def _down_directions(cam: CameraCalibration) -> np.ndarray:
    """Per pixel, the unit image direction in which a world-vertical line goes down."""
    H, W = cam.height_px, cam.width_px
    v, u = np.mgrid[0:H, 0:W]
    d = cam.rays(u.ravel(), v.ravel())
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p0 = cam.origin_m + d * 0.5
    p1 = p0 - np.array([0.0, 0.0, 0.01])
    uv0, _ = project_points(cam, p0)
    uv1, _ = project_points(cam, p1)
    g = uv1 - uv0
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    return g.reshape(H, W, 2)


class ObstacleDetector:
    """Detects parked cars and pedestrians in the four camera images. Build once per calibration."""

    def __init__(self, calibration: RigCalibration, config: DetectorConfig | None = None) -> None:
        self.calibration = calibration
        self.config = cfg = config or DetectorConfig()
        self.priors = {p.class_id: p for p in (cfg.parked_car, cfg.pedestrian)}
        self._tables = [_CameraTables(cam, self_mask(cam, cfg.ego), _down_directions(cam))
                        for cam in calibration.cameras]
        self._cos_edge = math.cos(math.radians(cfg.edge_angle_deg))
        n = int(math.ceil(2 * cfg.max_range_m / cfg.cell_m)) + 1
        self._grid_n = n
        k = 2 * int(math.ceil(cfg.gap_m / cfg.cell_m / 2)) + 1
        self._kernel = np.ones((k, k), np.uint8)
        self._refiner = SilhouetteRefiner(calibration.cameras, cfg.refine)
        self._masks: dict[str, list] = {}  # per class, per camera: (mask, care) of the last frame
        self._labels: dict[str, list] = {}

    # -- stage 1-2: silhouette points ------------------------------------------------------
    def silhouette_points(self, images: Mapping[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per class: (points N x 2 in base_link, is_contact N bool, camera index N int)."""
        cfg = self.config
        acc: dict[str, list] = {c: [[], [], []] for c in self.priors}
        nc = len(self._tables)
        self._masks = {c: [(None, None)] * nc for c in self.priors}
        self._labels = {c: [None] * nc for c in self.priors}
        for ci, t in enumerate(self._tables):
            img = images.get(t.cam.name)
            if img is None:
                continue
            cam = t.cam
            H, W = cam.height_px, cam.width_px
            if img.shape != (H, W, 3) or img.dtype != np.uint8:
                raise ImageError(f"camera {cam.name}: expected {H}x{W}x3 uint8, got {img.shape} {img.dtype}")
            red, yellow = classify(img, cfg.colours)
            red &= ~t.self_mask
            yellow &= ~t.self_mask
            blocked = red | yellow | t.self_mask  # a neighbour here hides the object's true edge
            for cls, mask, other in ((PARKED_CAR, red, yellow), (PEDESTRIAN, yellow, red)):
                if not mask.any():
                    continue
                nl, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
                small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < cfg.min_blob_px)
                if len(small) and cfg.min_blob_px > 1:
                    small = small[small > 0]
                    drop = np.isin(labels, small)
                    mask = mask & ~drop
                    labels[drop] = 0
                    if not mask.any():
                        continue
                if cfg.refine.enabled:
                    self._masks[cls][ci] = (mask, ~(t.self_mask | other))
                    self._labels[cls][ci] = labels
                prior = self.priors[cls]
                m8 = mask.view(np.uint8)
                inner = cv2.erode(m8, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
                vb, ub = np.nonzero(m8 > inner)
                if len(vb) == 0:
                    continue
                mf = m8.astype(np.float32)
                gx = cv2.Sobel(mf, cv2.CV_32F, 1, 0, ksize=3)[vb, ub]
                gy = cv2.Sobel(mf, cv2.CV_32F, 0, 1, ksize=3)[vb, ub]
                gn = np.hypot(gx, gy)
                ok = gn > 1e-6
                nx, ny = -gx / np.maximum(gn, 1e-6), -gy / np.maximum(gn, 1e-6)  # outward normal
                down = t.down[vb, ub]
                cosd = nx * down[:, 0] + ny * down[:, 1]
                # the outside neighbour along the normal must be visible background inside the image
                qu = np.rint(ub + 1.5 * nx).astype(int)
                qv = np.rint(vb + 1.5 * ny).astype(int)
                inside = (qu >= 0) & (qu < W) & (qv >= 0) & (qv < H)
                free = inside & ~blocked[np.clip(qv, 0, H - 1), np.clip(qu, 0, W - 1)]
                bottom = ok & free & (cosd > self._cos_edge)
                top = ok & free & (cosd < -self._cos_edge)
                pts, contact = [], []
                if bottom.any():
                    xy, good = ground_points(cam, ub[bottom] + 0.5 * nx[bottom], vb[bottom] + 0.5 * ny[bottom], 0.0)
                    pts.append(xy[good])
                    contact.append(np.ones(int(good.sum()), bool))
                use_top = not prior.round and cam.origin_m[2] > prior.height_m + cfg.top_margin_m
                if use_top and top.any():
                    xy, good = ground_points(cam, ub[top] + 0.5 * nx[top], vb[top] + 0.5 * ny[top], prior.height_m)
                    pts.append(xy[good])
                    contact.append(np.zeros(int(good.sum()), bool))
                if pts:
                    p = np.concatenate(pts)
                    acc[cls][0].append(p)
                    acc[cls][1].append(np.concatenate(contact))
                    acc[cls][2].append(np.full(len(p), ci, np.int16))
        out = {}
        r = cfg.max_range_m
        for cls, (p, c, k) in acc.items():
            p = np.concatenate(p) if p else np.zeros((0, 2))
            c = np.concatenate(c) if c else np.zeros(0, bool)
            k = np.concatenate(k) if k else np.zeros(0, np.int16)
            keep = (np.abs(p) < r).all(axis=1) if len(p) else np.zeros(0, bool)
            out[cls] = (p[keep], c[keep], k[keep])
        return out

    # -- stage 3: clusters -----------------------------------------------------------------
    def _clusters(self, pts: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Groups of point indices (connected within ``gap_m``) and the label grid lookup."""
        cfg = self.config
        ij = np.clip(np.floor((pts + cfg.max_range_m) / cfg.cell_m).astype(np.int32), 0, self._grid_n - 1)
        grid = np.zeros((self._grid_n, self._grid_n), np.uint8)
        grid[ij[:, 1], ij[:, 0]] = 1
        grid = cv2.dilate(grid, self._kernel)
        _, labels = cv2.connectedComponents(grid, connectivity=8)
        lab = labels[ij[:, 1], ij[:, 0]]
        order = np.argsort(lab, kind="stable")
        splits = np.flatnonzero(np.diff(lab[order])) + 1
        return [g for g in np.split(order, splits) if len(g) >= cfg.min_points]

    # -- stage 4: boxes --------------------------------------------------------------------
    def detect(self, images: Mapping[str, np.ndarray], ego_pose: Pose2D | tuple[float, float, float]) -> list[Detection]:
        """Detections from ``images`` {camera: H x W x 3 uint8 rgb}; ``ego_pose`` = base_link in odom."""
        ego = ego_pose if isinstance(ego_pose, Pose2D) else Pose2D(*ego_pose)
        origins = np.array([t.cam.origin_m[:2] for t in self._tables])
        out: list[Detection] = []
        for cls, (pts, contact, cams) in self.silhouette_points(images).items():
            prior = self.priors[cls]
            cp, ck, tp = pts[contact], cams[contact], pts[~contact]
            if len(cp) == 0:
                continue
            groups = self._clusters(cp)
            # top-face points join the cluster whose contact points are nearest (within a box length)
            owner = np.full(len(tp), -1)
            if len(tp) and groups:
                best = np.full(len(tp), np.inf)
                for gi, idx in enumerate(groups):
                    d = np.min(np.linalg.norm(tp[:, None, :] - cp[idx][None, :, :], axis=2), axis=1)
                    take = (d < best) & (d <= prior.length_m)
                    best[take], owner[take] = d[take], gi
            tk = cams[~contact]
            fits = []
            for gi, idx in enumerate(groups):
                eye = origins[np.bincount(ck[idx]).argmax()]
                tops = tp[owner == gi]
                fit = _fit_circle(cp[idx], eye, prior) if prior.round else _fit_box(cp[idx], tops, eye, prior)
                if fit is not None:
                    counts = np.bincount(np.concatenate([ck[idx], tk[owner == gi]]), minlength=len(origins))
                    fit = self._refined(cls, prior, fit, [int(c) for c in np.flatnonzero(counts >= self.config.refine.min_points)])
                    fits.append((len(idx) + len(tops), fit))
            fits.sort(key=lambda f: -f[0])
            kept: list[tuple[int, tuple]] = []
            for n, fit in fits:  # overlapping boxes of one object (a split cluster): keep the best supported
                if any(math.hypot(fit[0] - k[1][0], fit[1] - k[1][1]) < prior.width_m for k in kept):
                    continue
                kept.append((n, fit))
            for n, (bx, by, byaw, length, width) in kept:
                wx, wy = ego.to_world(np.array([[bx, by]]))[0]
                if prior.round:  # a cylinder has no heading: its box is the bounding square, aligned with odom
                    byaw = _wrap(-ego.yaw)
                out.append(Detection(class_id=cls, score=float(1.0 - math.exp(-n / 8.0)), x_m=float(wx), y_m=float(wy),
                                     yaw_rad=_wrap(byaw + ego.yaw), base_x_m=float(bx), base_y_m=float(by),
                                     base_yaw_rad=float(byaw), length_m=length, width_m=width, n_points=int(n)))
        return out


    def _refined(self, cls: str, prior: ObjectPrior, fit: tuple, cams: list[int]) -> tuple:
        """The fit after silhouette refinement (refine.py), when enabled and in range."""
        rc = self.config.refine
        bx, by, byaw, length, width = fit
        ego = self.config.ego
        r = math.hypot(bx - (ego.x_min_m + ego.x_max_m) / 2, by)
        if not rc.enabled or cls not in rc.classes or not cams or not (rc.min_range_m <= r <= rc.max_range_m):
            return fit
        out = self._refiner.refine((bx, by, byaw), (length, width, prior.height_m), prior.round, cams,
                                   self._masks[cls], self._labels[cls])
        if out is None:
            return fit
        (x, y, yaw), _ = out
        if math.hypot(x - bx, y - by) > prior.length_m:  # ran off: keep the fit
            return fit
        yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
        return x, y, (0.0 if prior.round else yaw), length, width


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


def _wrap(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


def _fit_circle(p: np.ndarray, eye: np.ndarray, prior: ObjectPrior):
    """Centre of a circle of the known radius through the contact points (Gauss-Newton)."""
    r = prior.width_m / 2
    m = p.mean(axis=0)
    d = m - eye
    d /= max(np.linalg.norm(d), 1e-9)
    c = m + d * r * 0.6
    for _ in range(6):
        diff = p - c
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
        res = dist - r
        J = -diff / dist[:, None]
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-5:
            break
    if np.linalg.norm(c - m) > 3 * r:  # degenerate: fall back to the push-back estimate
        c = m + d * r * 0.6
    return float(c[0]), float(c[1]), 0.0, prior.length_m, prior.width_m


def _fit_box(bottom: np.ndarray, top: np.ndarray, eye: np.ndarray, prior: ObjectPrior):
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
