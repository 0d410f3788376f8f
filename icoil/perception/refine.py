"""Silhouette refinement of h's boxes: the pose of a known-size solid whose projection best
matches the colour masks of the cameras that see it.

For a candidate pose (x, y, yaw in base_link), the solid (a box of the class's size, or a
cylinder as a 16-gon prism) is projected into each camera through its 3x4 matrix; its
silhouette is the convex hull of the projected vertices, drawn anti-aliased at 1/16 px
(``cv2.fillConvexPoly``, LINE_AA, shift 4) into a small region of interest. The cost is the
summed absolute difference between that coverage and the observed class mask over the
pixels that carry information (not the ego body, not the other class, which may occlude,
and not other blobs of the same class that do not touch the candidate's silhouette). A
coordinate descent over (x, y, yaw) with halving steps, started from the fit and, for boxes,
from the fit turned by 90 deg, finds the minimum (all probes of a step in one batched
evaluation). This uses the whole outline (near and far
edges, the top face, the sides) at sub-pixel weight instead of single contact rows; it is
what recovers the heading of a car 1-2 m away. Pure: masks in, pose out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .calibration import CameraCalibration

__all__ = ["RefineConfig", "SilhouetteRefiner", "camera_matrix"]


@dataclass(frozen=True, kw_only=True)
class RefineConfig:
    enabled: bool = True
    classes: tuple[str, ...] = ("parked_car", "pedestrian")  # classes refined
    min_range_m: float = 0.0  # refine objects at least this far from the footprint centre
    max_range_m: float = 2.6  # and at most this far (beyond: not worth the time)
    step_xy_m: float = 0.03  # first coordinate-descent step
    step_yaw_deg: float = 6.0
    levels: int = 3  # step halvings
    max_moves: int = 4  # moves per step size
    roi_margin_px: int = 5
    min_points: int = 3  # a camera takes part when it gave this many silhouette points
    cylinder_sides: int = 12
    band_px: int = 2  # pixels within this of the observed outline are compared


def camera_matrix(cam: CameraCalibration) -> np.ndarray:
    """3x4 projection base_link -> homogeneous pixel coordinates."""
    T = np.linalg.inv(cam.T_base_cam)
    return cam.K @ T[:3, :]


def _solid(length: float, width: float, height: float, round_: bool, sides: int) -> np.ndarray:
    """Vertices (N x 3) of the solid in its own frame (x along the length, z up from the ground)."""
    if round_:
        a = np.linspace(0, 2 * math.pi, sides, endpoint=False)
        ring = np.stack([np.cos(a) * width / 2, np.sin(a) * width / 2], axis=1)
    else:
        ring = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float) * (length / 2, width / 2)
    n = len(ring)
    return np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)]])


class _View:
    """One camera's share of one object: the informative pixels of its region of interest
    (centres u, v) and their target (1 = the class, 0 = background)."""

    def __init__(self, P: np.ndarray, u: np.ndarray, v: np.ndarray, target: np.ndarray) -> None:
        self.P = P
        self.uv1 = np.stack([u, v, np.ones_like(u)]).astype(np.float64)  # 3 x N
        self.target = target

    def costs(self, verts: np.ndarray) -> np.ndarray:
        """Per candidate (verts C x V x 3), the sum over the pixels of |coverage - target|;
        coverage = clip(0.5 + signed distance (px) of the pixel centre inside the projected
        convex silhouette, 0, 1) (a box-filtered edge). A candidate behind the camera costs 0."""
        h = verts @ self.P[:, :3].T + self.P[:, 3]  # C x V x 3
        C = len(verts)
        out = np.zeros(C)
        coefs, ok = [], []
        for i in range(C):
            if (h[i, :, 2] <= 1e-3).any():
                continue
            uv = (h[i, :, :2] / h[i, :, 2:3]).astype(np.float32)
            a = cv2.convexHull(uv, clockwise=False).reshape(-1, 2).astype(np.float64)
            b = np.concatenate([a[1:], a[:1]])
            e = b - a
            ln = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-9)
            sgn = 1.0 if float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])) > 0 else -1.0
            # inward distance (px) of pixel p to edge a->b: cross(e, p - a) / |e|, sign by orientation
            c = np.stack([-e[:, 1], e[:, 0], e[:, 1] * a[:, 0] - e[:, 0] * a[:, 1]], axis=1) * (sgn / ln)[:, None]
            coefs.append(c)
            ok.append(i)
        if not ok:
            return out
        E = max(len(c) for c in coefs)
        pad = np.tile(np.array([0.0, 0.0, 1e6]), (len(ok), E, 1))  # padding edges: always inside
        for k, c in enumerate(coefs):
            pad[k, :len(c)] = c
        d = (pad.reshape(-1, 3) @ self.uv1).reshape(len(ok), E, -1).min(axis=1)
        np.clip(d + 0.5, 0.0, 1.0, out=d)
        d -= self.target
        out[ok] = np.abs(d).sum(axis=1)
        return out


class SilhouetteRefiner:
    """Refines (x, y, yaw) of known-size objects against the per-camera class masks."""

    def __init__(self, cameras: tuple[CameraCalibration, ...], config: RefineConfig | None = None) -> None:
        self.config = config or RefineConfig()
        self.cameras = cameras
        self._P = [camera_matrix(c) for c in cameras]
        self._band = np.ones((2 * self.config.band_px + 1,) * 2, np.uint8)

    def _views(self, verts: np.ndarray, cams: list[int], masks: list, labels: list) -> list[_View]:
        cfg = self.config
        views = []
        for ci in cams:
            own, care_all = masks[ci]
            if own is None:
                continue
            P = self._P[ci]
            h = verts @ P[:, :3].T + P[:, 3]
            if (h[:, 2] <= 1e-3).any():
                continue
            uv = h[:, :2] / h[:, 2:3]
            H, W = own.shape
            m = cfg.roi_margin_px
            x0, y0 = max(int(uv[:, 0].min()) - m, 0), max(int(uv[:, 1].min()) - m, 0)
            x1, y1 = min(int(uv[:, 0].max()) + m + 2, W), min(int(uv[:, 1].max()) + m + 2, H)
            if x1 - x0 < 2 or y1 - y0 < 2:
                continue
            lab = labels[ci][y0:y1, x0:x1]
            # blobs of the class that touch the candidate's silhouette are this object; others: don't care
            sil = np.zeros((y1 - y0, x1 - x0), np.uint8)
            hull = cv2.convexHull(np.rint((uv - (x0, y0)) * 16).astype(np.int32))
            cv2.fillConvexPoly(sil, hull, 1, cv2.LINE_8, 4)
            ids = np.unique(lab[(sil > 0) & (lab > 0)])
            target = np.isin(lab, ids) & (lab > 0)
            care = care_all[y0:y1, x0:x1] & (target | (lab == 0))
            # only a band around the observed outline carries information near the optimum
            t8 = target.view(np.uint8)
            k = self._band
            care &= cv2.dilate(t8, k) > cv2.erode(t8, k, borderType=cv2.BORDER_REPLICATE)
            vv, uu = np.nonzero(care)
            views.append(_View(P, (uu + x0).astype(float), (vv + y0).astype(float), target[vv, uu].astype(float)))
        return views

    def refine(self, pose: tuple[float, float, float], size: tuple[float, float, float], round_: bool,
               cams: list[int], masks: list, labels: list) -> tuple[tuple[float, float, float], float] | None:
        """Best (x, y, yaw) in base_link and its cost, or None when no camera view is usable.

        ``masks[ci]`` = (class mask H x W bool, care mask H x W bool) of camera ci (or (None, None));
        ``labels[ci]`` = connected-component labels of the class mask."""
        cfg = self.config
        length, width, height = size
        base = _solid(length, width, height, round_, cfg.cylinder_sides)

        def verts(p):
            c, s = math.cos(p[2]), math.sin(p[2])
            v = base.copy()
            v[:, 0], v[:, 1] = p[0] + c * base[:, 0] - s * base[:, 1], p[1] + s * base[:, 0] + c * base[:, 1]
            return v

        views = self._views(verts(pose), cams, masks, labels)
        if not views:
            return None

        def costs(ps):
            v = np.stack([verts(p) for p in ps])
            return sum(w.costs(v) for w in views)

        starts = [tuple(pose)] if round_ else [tuple(pose), (pose[0], pose[1], pose[2] + math.pi / 2)]
        c0 = costs(starts)
        best_p, best_c = list(starts[int(np.argmin(c0))]), float(c0.min())
        dims = (0, 1) if round_ else (0, 1, 2)
        steps = [cfg.step_xy_m, cfg.step_xy_m, math.radians(cfg.step_yaw_deg)]
        for _ in range(cfg.levels):
            for _ in range(cfg.max_moves):  # best of the 2 x dims probes, until none is better
                probes = []
                for d in dims:
                    for sgn in (1.0, -1.0):
                        q = list(best_p)
                        q[d] += sgn * steps[d]
                        probes.append(q)
                c = costs(probes)
                k = int(np.argmin(c))
                if c[k] >= best_c:
                    break
                best_p, best_c = probes[k], float(c[k])
            steps = [s / 2 for s in steps]
        return (best_p[0], best_p[1], best_p[2]), best_c
