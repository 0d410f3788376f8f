"""h: oriented obstacle boxes from the surround images.

Method (docs/perception.md):
1. Colour classes per camera (colours.py): red = parked car, yellow = pedestrian, after a white
   balance against the floor's known colour; in noisy images (floor noise >= ``close_noise``)
   the class masks are closed (pinholes would be false contact edges); the pixels that show
   the ego car itself (rays that hit its body box) are masked out.
2. Silhouette edges per image column: an object pixel whose lower neighbour is background is a
   ground-contact point (the object's near bottom edge, z = 0); one whose upper neighbour is
   background lies on the far edge of the object's top face (z = the class's known height).
   Each is cast through the pixel boundary (v +- 0.5) onto its plane: metric points in base_link.
   The contact points are accurate (the camera is 0.22 m above them); the top points constrain
   the far side and the sides, with less depth precision.
3. The points of all four cameras are clustered per class on a 2.5 cm grid.
4. Each cluster gets a box of the class's known size (fits.py): yaw by L-shape fitting of the
   contact points; along each box axis the centre sits half a size behind the face the
   camera sees (contact points), or midway between the side limits when the camera looks along
   that face. Pedestrians: a circle of the known radius fitted to the contact points.
5. Each fit is refined against the class masks by silhouette matching (refine.py), nearest
   first, without the pixels where the class's other objects project (merged blobs of
   neighbouring cars); the tracker's predictions (``hints``) seed it, and settled parked cars
   are re-measured only every few frames (their track's pose stands in between,
   ``Detection.held``). Overlapping boxes of a class are one object: the matched one stays.
Pure core: images, the ego pose and optional hints in, detections out.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .bev import EgoBox, self_mask
from .calibration import CameraCalibration, Pose2D, RigCalibration, ground_points, project_points
from .colours import ColourRules, classify, floor_stats
from .errors import ConfigError, ImageError
from .fits import ObjectPrior, fit_box, fit_circle, wrap_angle
from .metrics import oriented_iou
from .refine import RefineConfig, SilhouetteRefiner

__all__ = ["ObjectPrior", "DetectorConfig", "Detection", "ObstacleDetector", "PARKED_CAR", "PEDESTRIAN"]

log = logging.getLogger(__name__)

PARKED_CAR, PEDESTRIAN = "parked_car", "pedestrian"
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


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
    # ... when most of its points come from a clean image (floor noise under close_noise) and it
    # lies within refine.max_range_m: there a 3-point cluster is an object's short edge (a
    # pedestrian or a car end 1.5-2 m away), not noise
    min_points_clean: int = 3
    top_margin_m: float = 0.02  # top points are used only when the camera is this much above the top
    edge_angle_deg: float = 60.0  # silhouette normals within this of the world's down (up) are contact (top) edges
    min_blob_px: int = 6  # colour blobs smaller than this (image noise) are dropped
    # classes whose bottom edge hidden behind the own car's body counts as a contact edge (at the
    # line of sight over the body: at most the blind band's depth beyond the true one, ~12 cm in
    # front of the bumper with the twin's rig); () = only visible contact edges, as before
    hidden_contact_classes: tuple[str, ...] = ("pedestrian",)
    hidden_starts_m: tuple[float, ...] = (0.03, 0.06, 0.09, 0.12)  # ... and their refinement also starts this much nearer
    close_px: int = 3  # class masks of noisy images are closed with a square this size (0 / 1: never) ...
    close_noise: float = 2.0  # ... when the floor's pixel noise (colours.floor_stats) is at least this (levels)
    refine: RefineConfig = field(default_factory=RefineConfig)  # silhouette refinement (refine.py)
    refine_min_support: int = 0  # clusters with fewer silhouette points are not refined (noise blobs)
    exclude_min_dist_m: float = 0.35  # fits at least this far apart are different objects (refine.exclude_others)
    exclude_unrefined: bool = True  # also exclude the fits not refined yet (farther ones)
    max_overlap_iou: float = 0.05  # a box overlapping a better-supported one of its class more than this is dropped
    hint_gate_m: float = 0.20  # a track prediction this close to a fit seeds its refinement
    hint_min_hits: int = 3  # tracks with fewer detections do not seed (new objects get the full search)
    hold_classes: tuple[str, ...] = ("parked_car",)  # static classes whose confirmed tracks are re-measured
    refresh_frames: int = 3  # only every this many frames (staggered by track id); else the track's pose stands
    hold_max_cost: float = 0.08  # ... and only while its last refinement's mean cost per pixel was at most this
    # overlapping fits of one class (pieces of one object: a split blob, or one seen by two
    # cameras) keep the one whose silhouette matched its pixels best (mean refinement cost),
    # not the one with the most points; False: the most points
    split_by_cost: bool = True

    def __post_init__(self) -> None:
        if (self.refresh_frames < 1 or self.hint_gate_m < 0 or self.min_points < 1 or self.min_points_clean < 1
                or self.cell_m <= 0):
            raise ConfigError(f"bad detector config: refresh_frames {self.refresh_frames}, hint_gate_m "
                              f"{self.hint_gate_m}, min_points {self.min_points} / {self.min_points_clean}, "
                              f"cell_m {self.cell_m}")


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
    held: bool = False  # the pose is the hinted track's (a confirmed static track not re-measured this frame)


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
        self._hints: dict[str, np.ndarray] = {}
        self._frame = 0
        k = self.config.close_px
        self._close = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k > 1 else None
        self._track_cost: dict[int, float] = {}  # track id -> mean cost of its last refinement
        self._noisy: list[bool] = [False] * len(self._tables)  # per camera, this frame's image is noisy

    # -- stage 1-2: silhouette points ------------------------------------------------------
    def silhouette_points(self, images: Mapping[str, np.ndarray]
                          ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per class: (points N x 2 in base_link, is_contact N bool, camera index N int, is a
        contact point standing in for one the own body hides N bool)."""
        cfg = self.config
        acc: dict[str, list] = {c: [[], [], [], []] for c in self.priors}
        nc = len(self._tables)
        self._masks = {c: [(None, None)] * nc for c in self.priors}
        self._labels = {c: [None] * nc for c in self.priors}
        present = []
        for ci, t in enumerate(self._tables):
            img = images.get(t.cam.name)
            if img is None:
                continue
            H, W = t.cam.height_px, t.cam.width_px
            if img.shape != (H, W, 3) or img.dtype != np.uint8:
                raise ImageError(f"camera {t.cam.name}: expected {H}x{W}x3 uint8, got {img.shape} {img.dtype}")
            present.append((ci, img))
        if not present:
            return {c: (np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0, np.int16), np.zeros(0, bool))
                    for c in self.priors}
        stats = [floor_stats(img, cfg.colours) for _, img in present]  # white balance and noise per image
        offsets = [o for o, _ in stats]
        if len({img.shape[1] for _, img in present}) == 1:  # one classify call on the stacked images
            stack_off = np.concatenate([np.broadcast_to(o, (img.shape[0], 1, 3)) for (_, img), o in zip(present, offsets)])
            red_all, yellow_all = classify(np.concatenate([img for _, img in present]), cfg.colours, stack_off)
        else:
            pairs = [classify(img, cfg.colours, o) for (_, img), o in zip(present, offsets)]
            red_all, yellow_all = np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])
        row = 0
        self._noisy = [False] * len(self._tables)
        for (ci, img), (_, noise) in zip(present, stats):
            self._noisy[ci] = bool(noise >= cfg.close_noise)
            t = self._tables[ci]
            cam = t.cam
            H, W = cam.height_px, cam.width_px
            red, yellow = red_all[row:row + H], yellow_all[row:row + H]
            row += H
            if self._close is not None and noise >= cfg.close_noise:  # noise pinholes: false contact edges
                red = cv2.morphologyEx(red.view(np.uint8), cv2.MORPH_CLOSE, self._close).view(bool)
                yellow = cv2.morphologyEx(yellow.view(np.uint8), cv2.MORPH_CLOSE, self._close).view(bool)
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
                    lut = np.zeros(nl, bool)
                    lut[small] = True
                    drop = lut[labels]
                    mask = mask & ~drop
                    labels[drop] = 0
                    if not mask.any():
                        continue
                if cfg.refine.enabled:
                    self._masks[cls][ci] = (mask, ~(t.self_mask | other))
                    self._labels[cls][ci] = labels
                prior = self.priors[cls]
                # edges on the kept blobs' bounding box + 2 px (outside it the mask is 0, so the
                # erosion and the 3x3 gradient at every boundary pixel are those of the full image)
                keep = stats[1:, cv2.CC_STAT_AREA] >= (cfg.min_blob_px if cfg.min_blob_px > 1 else 0)
                s = stats[1:][keep]
                x0 = max(int(s[:, cv2.CC_STAT_LEFT].min()) - 2, 0)
                y0 = max(int(s[:, cv2.CC_STAT_TOP].min()) - 2, 0)
                x1 = min(int((s[:, cv2.CC_STAT_LEFT] + s[:, cv2.CC_STAT_WIDTH]).max()) + 2, W)
                y1 = min(int((s[:, cv2.CC_STAT_TOP] + s[:, cv2.CC_STAT_HEIGHT]).max()) + 2, H)
                m8 = np.ascontiguousarray(mask[y0:y1, x0:x1]).view(np.uint8)
                inner = cv2.erode(m8, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
                vb, ub = np.nonzero(m8 > inner)
                if len(vb) == 0:
                    continue
                sx, sy = cv2.spatialGradient(m8)  # 3x3 Sobel, int16
                gx = sx[vb, ub].astype(np.float64)
                gy = sy[vb, ub].astype(np.float64)
                vb, ub = vb + y0, ub + x0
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
                down_edge = ok & (cosd > self._cos_edge)
                bottom = down_edge & free
                if cls in cfg.hidden_contact_classes:
                    # the object's bottom hidden by the own car's body (a pedestrian right in front
                    # of the bumper: its feet are below the bonnet's line of sight): the edge where
                    # the body hides it, cast onto the ground, stands in for the contact points
                    # (the body is in ``blocked``, so these are never ``free`` ones)
                    hidden = down_edge & inside & t.self_mask[np.clip(qv, 0, H - 1), np.clip(qu, 0, W - 1)]
                    bottom = bottom | hidden
                else:
                    hidden = np.zeros_like(bottom)
                top = ok & free & (cosd < -self._cos_edge)
                pts, contact, hid = [], [], []
                if bottom.any():
                    xy, good = ground_points(cam, ub[bottom] + 0.5 * nx[bottom], vb[bottom] + 0.5 * ny[bottom], 0.0)
                    pts.append(xy[good])
                    contact.append(np.ones(int(good.sum()), bool))
                    hid.append(hidden[bottom][good])
                use_top = not prior.round and cam.origin_m[2] > prior.height_m + cfg.top_margin_m
                if use_top and top.any():
                    xy, good = ground_points(cam, ub[top] + 0.5 * nx[top], vb[top] + 0.5 * ny[top], prior.height_m)
                    pts.append(xy[good])
                    contact.append(np.zeros(int(good.sum()), bool))
                    hid.append(np.zeros(int(good.sum()), bool))
                if pts:
                    p = np.concatenate(pts)
                    acc[cls][0].append(p)
                    acc[cls][1].append(np.concatenate(contact))
                    acc[cls][2].append(np.full(len(p), ci, np.int16))
                    acc[cls][3].append(np.concatenate(hid))
        return self._gathered(acc)

    def _gathered(self, acc: dict[str, list]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """The per-class point lists concatenated, points beyond ``max_range_m`` dropped."""
        out = {}
        r = self.config.max_range_m
        for cls, (p, c, k, h) in acc.items():
            p = np.concatenate(p) if p else np.zeros((0, 2))
            c = np.concatenate(c) if c else np.zeros(0, bool)
            k = np.concatenate(k) if k else np.zeros(0, np.int16)
            h = np.concatenate(h) if h else np.zeros(0, bool)
            keep = (np.abs(p) < r).all(axis=1) if len(p) else np.zeros(0, bool)
            out[cls] = (p[keep], c[keep], k[keep], h[keep])
        return out

    # -- stage 3: clusters -----------------------------------------------------------------
    def _clusters(self, pts: np.ndarray, min_points: int) -> list[np.ndarray]:
        """Groups of point indices (connected within ``gap_m``), each with at least
        ``min_points``. The grid is cut to the points' bounding box plus the dilation radius
        (within the full grid): the same components, a fraction of the cells."""
        cfg = self.config
        n = self._grid_n
        ij = np.clip(np.floor((pts + cfg.max_range_m) / cfg.cell_m).astype(np.int32), 0, n - 1)
        pad = self._kernel.shape[0] // 2 + 1
        lo = np.maximum(ij.min(axis=0) - pad, 0)
        hi = np.minimum(ij.max(axis=0) + pad + 1, n)
        ij = ij - lo
        grid = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        grid[ij[:, 1], ij[:, 0]] = 1
        grid = cv2.dilate(grid, self._kernel)
        _, labels = cv2.connectedComponents(grid, connectivity=8)
        lab = labels[ij[:, 1], ij[:, 0]]
        order = np.argsort(lab, kind="stable")
        splits = np.flatnonzero(np.diff(lab[order])) + 1
        return [g for g in np.split(order, splits) if len(g) >= min_points]

    # -- stage 4: boxes --------------------------------------------------------------------
    def detect(self, images: Mapping[str, np.ndarray], ego_pose: Pose2D | tuple[float, float, float],
               hints: Sequence | None = None) -> list[Detection]:
        """Detections from ``images`` {camera: H x W x 3 uint8 rgb}; ``ego_pose`` = base_link in odom.

        ``hints``: the tracker's predictions for this frame (``Tracker.predict``; anything with
        class_id, x_m, y_m, yaw_rad in odom and hits). A fit near a confirmed hint starts its
        silhouette refinement from the hint with a short search (refine.py), much cheaper
        than the full search that new or poorly-matching objects get."""
        ego = ego_pose if isinstance(ego_pose, Pose2D) else Pose2D(*ego_pose)
        self._hints = self._local_hints(hints or (), ego)
        self._frame += 1
        if len(self._track_cost) > 256:  # forget ids no longer hinted
            live = {int(i) for h in self._hints.values() for i in h[:, 3]}
            self._track_cost = {k: v for k, v in self._track_cost.items() if k in live}
        origins = np.array([t.cam.origin_m[:2] for t in self._tables])
        out: list[Detection] = []
        for cls, (pts, contact, cams, hidden) in self.silhouette_points(images).items():
            prior = self.priors[cls]
            cp, ck, tp, ch = pts[contact], cams[contact], pts[~contact], hidden[contact]
            if len(cp) == 0:
                continue
            cfg = self.config
            groups = self._clusters(cp, min(cfg.min_points, cfg.min_points_clean))
            if cfg.min_points_clean < cfg.min_points:
                # the fewer points only from a clean image (hard-level noise: precision 0.83 -> 0.79)
                groups = [g for g in groups
                          if len(g) >= cfg.min_points or not self._noisy[int(np.bincount(ck[g]).argmax())]]
            # top-face points join the cluster whose contact points are nearest (within a box length)
            owner = np.full(len(tp), -1)
            if len(tp) and groups:
                best = np.full(len(tp), np.inf)
                for gi, idx in enumerate(groups):
                    d = np.min(np.linalg.norm(tp[:, None, :] - cp[idx][None, :, :], axis=2), axis=1)
                    take = (d < best) & (d <= prior.length_m)
                    best[take], owner[take] = d[take], gi
            tk = cams[~contact]
            cand = []  # (support, fit, cameras)
            for gi, idx in enumerate(groups):
                eye = origins[np.bincount(ck[idx]).argmax()]
                tops = tp[owner == gi]
                fit = fit_circle(cp[idx], eye, prior) if prior.round else fit_box(cp[idx], tops, eye, prior)
                if fit is not None and len(idx) < cfg.min_points and self._range(fit) > cfg.refine.max_range_m:
                    # a small cluster beyond the refinement's range is not checked against the
                    # silhouette: dropped (easy seed 2: a piece of a car end 3 m away, a box 19 cm
                    # off that also pulled its neighbour's fit 5 cm)
                    fit = None
                if fit is not None:
                    counts = np.bincount(np.concatenate([ck[idx], tk[owner == gi]]), minlength=len(origins))
                    starts = []
                    if ch[idx].mean() > 0.5:
                        # mostly hidden contact: the true near edge lies up to the blind band's
                        # depth nearer the camera than these points; the refinement also starts
                        # from poses shifted that way (from the fit alone it stops in a local
                        # minimum 4-9 cm too far out when the view is cut by the image side)
                        u = np.array(fit[:2]) - eye
                        u /= max(float(np.linalg.norm(u)), 1e-9)
                        starts = [(fit[0] - u[0] * s, fit[1] - u[1] * s, fit[2]) for s in self.config.hidden_starts_m]
                    cand.append((len(idx) + len(tops), fit,
                                 [int(c) for c in np.flatnonzero(counts >= self.config.refine.min_points)], starts))
            fits = self._refine_all(cls, prior, cand)
            # silhouette-matched first, then the best match (split pieces) or the best supported
            fits.sort(key=lambda f: (-f[2], f[3] if self.config.split_by_cost else 0.0, -f[0]))
            fits = [f[:2] for f in fits]
            kept: list[tuple[int, tuple]] = []
            for n, fit in fits:  # overlapping boxes of one object (a split cluster): keep the first in that order
                if any(math.hypot(fit[0] - k[1][0], fit[1] - k[1][1]) < prior.width_m for k in kept):
                    continue
                if not prior.round and any(
                        math.hypot(fit[0] - k[1][0], fit[1] - k[1][1]) < prior.length_m + prior.width_m
                        and oriented_iou(fit[:5], k[1][:5]) > self.config.max_overlap_iou for k in kept):
                    continue  # boxes of one class do not overlap: the less supported is a split of the other
                kept.append((n, fit))
            for n, (bx, by, byaw, length, width, *held) in kept:
                wx, wy = ego.to_world(np.array([[bx, by]]))[0]
                if prior.round:  # a cylinder has no heading: its box is the bounding square, aligned with odom
                    byaw = wrap_angle(-ego.yaw)
                out.append(Detection(class_id=cls, score=float(1.0 - math.exp(-n / 8.0)), x_m=float(wx), y_m=float(wy),
                                     yaw_rad=wrap_angle(byaw + ego.yaw), base_x_m=float(bx), base_y_m=float(by),
                                     base_yaw_rad=float(byaw), length_m=length, width_m=width, n_points=int(n),
                                     held=bool(held and held[0])))
        return out

    def _refine_all(self, cls: str, prior: ObjectPrior, cand: list) -> list[tuple[int, tuple, bool, float]]:
        """Refines the fits of one class (``cand``: support, fit, cameras) nearest first; each
        refinement ignores the pixels where the class's other objects project
        (``RefineConfig.exclude_others``: a neighbour whose blob merges with this one's does
        not pull it): those refined before it at their refined pose, the others (with
        ``exclude_unrefined``) at their fit. A fit whose class pixels they explain (a piece
        of one of them, or hidden behind them) is dropped. Fits nearer than
        ``exclude_min_dist_m`` or overlapping are taken for pieces of one object
        (``_separate``), not excluded, and left to the overlap test after refinement.
        Returns (support, fit, matched: refined or held, mean cost per pixel of the match: the
        refinement's, a held track's last one, inf when not refined) per kept fit."""
        cfg = self.config
        order = sorted(range(len(cand)), key=lambda i: self._range(cand[i][1]))
        done: list[tuple] = []
        out: list[tuple[int, tuple, bool, float]] = []  # (support, fit, refined or held, cost)
        for k, i in enumerate(order):
            n, fit, cams, starts = cand[i]
            fit0, cost = fit, math.inf
            if n >= cfg.refine_min_support:
                rest = [cand[j][1] for j in order[k + 1:]] if cfg.exclude_unrefined else []
                others = [p[:3] for p in done + rest if self._separate(prior, fit, p)]
                fit, cost = self._refined(cls, prior, fit, cams, others, starts)
                if fit is None:  # its pixels are those of the objects refined before it
                    continue
            done.append(fit)
            out.append((n, fit, fit is not fit0, cost))
        return out

    def _range(self, fit: tuple) -> float:
        """A fit's distance (m) from the ego footprint's centre."""
        ego = self.config.ego
        return math.hypot(fit[0] - (ego.x_min_m + ego.x_max_m) / 2, fit[1])

    def _separate(self, prior: ObjectPrior, a: tuple, b: tuple) -> bool:
        """Whether fits ``a`` and ``b`` are two objects (far enough apart and, for boxes, not
        overlapping) rather than two pieces of one (a split cluster)."""
        d = math.hypot(a[0] - b[0], a[1] - b[1])
        if d < self.config.exclude_min_dist_m:
            return False
        if prior.round or d >= prior.length_m + prior.width_m:
            return True
        return oriented_iou(tuple(a[:3]) + (prior.length_m, prior.width_m),
                            tuple(b[:3]) + (prior.length_m, prior.width_m)) <= self.config.max_overlap_iou

    def _local_hints(self, hints: Sequence, ego: Pose2D) -> dict[str, np.ndarray]:
        """Per class, the confirmed hints in base_link: K x 4 (x, y, yaw, track id)."""
        out: dict[str, list] = {}
        for h in hints:
            if getattr(h, "hits", self.config.hint_min_hits) >= self.config.hint_min_hits:
                out.setdefault(h.class_id, []).append((h.x_m, h.y_m, h.yaw_rad, getattr(h, "track_id", 0)))
        res = {}
        for cls, v in out.items():
            a = np.array(v, float)
            res[cls] = np.column_stack([ego.to_local(a[:, :2]), a[:, 2] - ego.yaw, a[:, 3]])
        return res

    def _seed(self, cls: str, x: float, y: float) -> tuple[tuple[float, float, float], int] | None:
        """The nearest confirmed hint within the gate: (pose in base_link, track id)."""
        h = self._hints.get(cls)
        if h is None or not len(h):
            return None
        d = np.hypot(h[:, 0] - x, h[:, 1] - y)
        k = int(np.argmin(d))
        if d[k] > self.config.hint_gate_m:
            return None
        return (float(h[k, 0]), float(h[k, 1]), float(h[k, 2])), int(h[k, 3])

    def _refined(self, cls: str, prior: ObjectPrior, fit: tuple, cams: list[int], others: list = (),
                 starts: list = ()) -> tuple[tuple | None, float]:
        """(The fit after silhouette refinement (refine.py), when enabled and in range, and the
        match's mean cost per pixel: the refinement's, a held track's last one, inf when not
        refined.) The pixels where ``others`` (poses in base_link) project are not compared;
        ``starts``: more start poses for the search. The fit is None when they cover nearly all
        of the object's pixels (refine.py ``explained``)."""
        rc = self.config.refine
        bx, by, byaw, length, width = fit
        r = self._range(fit)
        if not rc.enabled or cls not in rc.classes or not cams or not (rc.min_range_m <= r <= rc.max_range_m):
            return fit, math.inf
        hint = self._seed(cls, bx, by)
        cfg = self.config
        if (hint is not None and cls in cfg.hold_classes and (self._frame + hint[1]) % cfg.refresh_frames
                and self._track_cost.get(hint[1], math.inf) <= cfg.hold_max_cost):
            # a confirmed static track that matched well when last re-measured: its pose stands
            # for this frame's measurement (no refinement)
            return (hint[0][0], hint[0][1], hint[0][2], length, width, True), self._track_cost[hint[1]]
        out = self._refiner.refine((bx, by, byaw), (length, width, prior.height_m), prior.round, cams,
                                   self._masks[cls], self._labels[cls], seed=None if hint is None else hint[0],
                                   others=others, starts=starts, clean=not any(self._noisy[c] for c in cams))
        if out is None:
            return (None if self._refiner.explained else fit), math.inf
        (x, y, yaw), cost = out
        if hint is not None:
            self._track_cost[hint[1]] = cost
        reach = prior.length_m + max((math.hypot(sx - bx, sy - by) for sx, sy, _ in starts), default=0.0)
        if math.hypot(x - bx, y - by) > reach:  # ran off: keep the fit
            return fit, math.inf
        yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
        return (x, y, (0.0 if prior.round else yaw), length, width), cost
