"""Silhouette refinement of h's boxes: the pose of a known-size solid whose projection best
matches the colour masks of the cameras that see it.

For a candidate pose (x, y, yaw in base_link), the solid (a box of the class's size, or a
cylinder as a 12-gon prism) is projected into each camera through its 3x4 matrix; its
silhouette is the convex hull of the projected vertices, and the coverage of a pixel is
clip(0.5 + signed distance of its centre inside the hull, 0, 1) (a box-filtered edge). The
cost is the summed |coverage - class mask| over the pixels that carry information: a band
around the observed outline, not the ego body, not the other class (which may occlude), not
other blobs of the same class that do not touch the candidate's silhouette.

The search scores a grid of start poses in one batch (the fit turned by 0/45/90/135 deg and
shifted by half the length-width difference), then runs a coordinate descent over
(x, y, yaw) with halving steps from the best start and from the best start of another
heading, in lockstep (every move's probes of both in one batched evaluation). Seeded by a
track's prediction it runs only the finest step. Everything per candidate is vectorised
(hull_edge_lines, _Views.costs): numpy calls, not candidates, are what cost time here.
This uses the whole outline (near and far edges, the top face, the sides) at sub-pixel
weight instead of single contact rows; it is what recovers the heading of a car 1-2 m away.
Pure: masks in, pose out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .calibration import CameraCalibration
from .errors import ConfigError

__all__ = ["RefineConfig", "SilhouetteRefiner", "camera_matrix"]


@dataclass(frozen=True, kw_only=True)
class RefineConfig:
    enabled: bool = True
    classes: tuple[str, ...] = ("parked_car", "pedestrian")  # classes refined
    min_range_m: float = 0.0  # refine objects at least this far from the footprint centre
    max_range_m: float = 2.6  # and at most this far (beyond: not worth the time)
    step_xy_m: float = 0.02  # first coordinate-descent step
    step_yaw_deg: float = 4.0
    levels: int = 2  # step sizes (halved after each)
    max_moves: int = 4  # moves per step size
    roi_margin_px: int = 5
    min_points: int = 3  # a camera takes part when it gave this many silhouette points
    cylinder_sides: int = 12
    band_px: int = 2  # pixels within this of the observed outline are compared
    start_yaws_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0)  # full search: start headings off the fit
    seed_round: bool = False  # seed cylinders too (off: a far pedestrian's depth is flat in the cost, a seed would lock the track's bias in)
    seeded_levels: int = 1  # with a track's prediction as seed: only the finest levels run
    seeded_max_cost: float = 0.25  # mean cost per pixel above which a seeded result is redone in full

    def __post_init__(self) -> None:
        if (self.levels < 1 or self.max_moves < 1 or self.step_xy_m <= 0 or self.step_yaw_deg <= 0
                or self.seeded_levels < 1 or not self.start_yaws_deg or self.cylinder_sides < 3):
            raise ConfigError(f"bad refinement config {self}")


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
    z = np.zeros((n, 1))
    return np.concatenate([np.hstack([ring, z]), np.hstack([ring, z + height])])


def _prism_edges(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex index pairs (i, j) of the edges of an n-gon prism (bottom ring 0..n-1, top n..2n-1)."""
    k = np.arange(n)
    i = np.concatenate([k, n + k, k])
    j = np.concatenate([(k + 1) % n, n + (k + 1) % n, n + k])
    return i, j


def hull_edge_lines(uv: np.ndarray, edges: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Inward edge lines of the convex silhouettes of C projected convex solids at once
    (uv C x V x 2 px, ``edges`` = the solid's edges as vertex index arrays (i, j)).

    Returns C x E x 3 coefficients (a, b, c): a u + b v + c = signed distance (px) of the
    pixel centre (u, v) inside hull edge e, positive inside; rows of edges not on a hull are
    (0, 0, 1e6) (always inside, never the minimum). The outline of a projected convex solid
    is made of projected solid edges, so only those are candidates; an edge is on the hull
    when every vertex lies on one side of its line (vectorised, no per-candidate hull call).
    Two edges on one supporting line (collinear vertices) give the same line twice, which
    leaves the minimum unchanged. Written for few numpy calls (they dominate at these sizes)."""
    I, J = edges
    a = uv[:, I]  # C x P x 2
    e = uv[:, J] - a
    # line (nx, ny, c0) with nx u + ny v + c0 = cross(e, p - a): left of the edge positive
    L = np.empty(e.shape[:2] + (3,))
    L[..., 0] = -e[..., 1]
    L[..., 1] = e[..., 0]
    L[..., 2] = e[..., 1] * a[..., 0] - e[..., 0] * a[..., 1]
    uv1 = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], axis=2)  # C x V x 3
    s = L @ uv1.transpose(0, 2, 1)  # C x P x V: every vertex against every edge line
    ln = np.hypot(L[..., 0], L[..., 1])
    tol = 1e-6 * ln
    pos = s.min(axis=2) >= -tol
    neg = s.max(axis=2) <= tol
    hull = (pos ^ neg) & (ln > 1e-6)  # both: every vertex on the line (degenerate)
    L *= (np.where(pos, 1.0, -1.0) / np.maximum(ln, 1e-9))[..., None]
    L[~hull] = (0.0, 0.0, 1e6)
    if hull.shape[1] > 16:  # many solid edges (cylinders): keep the hull's only
        E = max(int(hull.sum(axis=1).max()), 1)
        order = np.argsort(~hull, axis=1, kind="stable")[:, :E]
        L = np.take_along_axis(L, order[..., None], axis=1)
    return L


class _Views:
    """All cameras' shares of one object: the informative pixels of each region of interest
    (centres u, v, all views concatenated) and their target (1 = the class, 0 = background).
    One cost evaluation covers every view (each view's lines are evaluated on all pixels and
    masked to its own: cheaper than a call per view at these sizes).

    Projection of the solid (object-frame vertices ``base`` V x 3) at pose (x, y, yaw): with
    P = [A B Cz D] (columns), h_k = x A + y B + cos(yaw) U_k + sin(yaw) W_k + Z_k, where
    U_k = A vx_k + B vy_k, W_k = B vx_k - A vy_k, Z_k = Cz vz_k + D: one matmul per call."""

    def __init__(self, Ps: list[np.ndarray], pixels: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 edges: tuple[np.ndarray, np.ndarray], base: np.ndarray) -> None:
        P = np.stack(Ps)  # nv x 3 x 4
        A, B, Cz, D = (P[:, None, :, i] for i in range(4))  # nv x 1 x 3
        vx, vy, vz = (base[None, :, i, None] for i in range(3))  # 1 x V x 1
        V = len(base)
        self.basis = np.stack([np.broadcast_to(A, (len(P), V, 3)), np.broadcast_to(B, (len(P), V, 3)),
                               A * vx + B * vy, B * vx - A * vy, Cz * vz + D], axis=1).reshape(len(P), 5, V * 3)
        self.nv, self.V = len(P), V
        self.edges = edges
        u = np.concatenate([p[0] for p in pixels])
        v = np.concatenate([p[1] for p in pixels])
        self.uv1 = np.stack([u, v, np.ones_like(u)]).astype(np.float32)  # 3 x N
        t = np.concatenate([p[2] for p in pixels]).astype(np.float32)
        self.sigma = 1.0 - 2.0 * t  # |clip(0.5 + d) - t| = clip(0.5 + sigma d) for t in {0, 1}
        self.n_px = len(u)
        ends = np.cumsum([len(p[0]) for p in pixels])
        self.parts = [(np.ascontiguousarray(self.uv1[:, e - len(p[0]):e]), self.sigma[e - len(p[0]):e])
                      for e, p in zip(ends, pixels)]  # per view: pixels 3 x n_i, signs n_i

    def costs(self, poses: np.ndarray) -> np.ndarray:
        """Per candidate pose (C x 3: x, y, yaw in base_link), the sum over the pixels of
        |coverage - target|; coverage = clip(0.5 + signed distance (px) of the pixel centre
        inside the projected convex silhouette, 0, 1) (a box-filtered edge). A candidate
        behind a camera costs 0 there."""
        C = len(poses)
        k = np.empty((C, 5))
        k[:, :2] = poses[:, :2]
        k[:, 2] = np.cos(poses[:, 2])
        k[:, 3] = np.sin(poses[:, 2])
        k[:, 4] = 1.0
        h = (k @ self.basis).reshape(self.nv, C, self.V, 3)
        z = h[..., 2]
        ok = z.min(axis=2) > 1e-3  # nv x C
        uv = h[..., :2] / np.maximum(z, 1e-3)[..., None]
        coef = hull_edge_lines(uv.reshape(self.nv * C, self.V, 2), self.edges).astype(np.float32)
        E = coef.shape[1]
        coef = coef.reshape(self.nv, C * E, 3)
        out = np.zeros(C)
        for i, (uv1, sigma) in enumerate(self.parts):  # each view's lines on its own pixels only
            d = (coef[i] @ uv1).reshape(C, E, -1).min(axis=1)  # C x n_i
            d *= sigma
            d += 0.5
            np.clip(d, 0.0, 1.0, out=d)
            out += np.where(ok[i], d.sum(axis=1, dtype=np.float64), 0.0)  # behind the camera: 0
        return out


class SilhouetteRefiner:
    """Refines (x, y, yaw) of known-size objects against the per-camera class masks."""

    def __init__(self, cameras: tuple[CameraCalibration, ...], config: RefineConfig | None = None) -> None:
        self.config = config or RefineConfig()
        self.cameras = cameras
        self._P = [camera_matrix(c) for c in cameras]
        self._band = np.ones((2 * self.config.band_px + 1,) * 2, np.uint8)

    def _views(self, verts: np.ndarray, cams: list[int], masks: list, labels: list,
               edges: tuple[np.ndarray, np.ndarray], base: np.ndarray) -> _Views | None:
        cfg = self.config
        Ps, pixels = [], []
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
            lut = np.zeros(int(lab.max()) + 1, bool)
            lut[lab[sil > 0]] = True
            lut[0] = False
            target = lut[lab]
            care = care_all[y0:y1, x0:x1] & (target | (lab == 0))
            # only a band around the observed outline carries information near the optimum
            t8 = target.view(np.uint8)
            k = self._band
            care &= cv2.dilate(t8, k) > cv2.erode(t8, k, borderType=cv2.BORDER_REPLICATE)
            vv, uu = np.nonzero(care)
            if len(uu):
                Ps.append(P)
                pixels.append(((uu + x0).astype(np.float32), (vv + y0).astype(np.float32), target[vv, uu]))
        return _Views(Ps, pixels, edges, base) if Ps else None

    def refine(self, pose: tuple[float, float, float], size: tuple[float, float, float], round_: bool,
               cams: list[int], masks: list, labels: list, *, seed: tuple[float, float, float] | None = None,
               ) -> tuple[tuple[float, float, float], float] | None:
        """Best (x, y, yaw) in base_link and its mean cost per compared pixel (0 = a perfect
        match, 1 = all wrong), or None when no camera view is usable.

        ``masks[ci]`` = (class mask H x W bool, care mask H x W bool) of camera ci (or (None, None));
        ``labels[ci]`` = connected-component labels of the class mask. Without ``seed`` the
        descent starts from the start grid around ``pose`` (``_starts``) with the full
        schedule. With ``seed`` (a track's predicted pose in base_link; boxes only unless
        ``seed_round``) the grid plus ``seed`` start a short descent (``seeded_levels`` finest
        levels); if that ends above ``seeded_max_cost`` the full schedule runs as without."""
        cfg = self.config
        length, width, height = size
        base = _solid(length, width, height, round_, cfg.cylinder_sides)

        c, s = math.cos(pose[2]), math.sin(pose[2])
        verts = base.copy()
        verts[:, 0] = pose[0] + c * base[:, 0] - s * base[:, 1]
        verts[:, 1] = pose[1] + s * base[:, 0] + c * base[:, 1]
        views = self._views(verts, cams, masks, labels, _prism_edges(len(base) // 2), base)
        if views is None:
            return None
        n_px = max(views.n_px, 1)

        def costs(ps):
            return views.costs(np.asarray(ps, float).reshape(-1, 3))

        dims = (0, 1) if round_ else (0, 1, 2)
        if seed is not None and not (round_ and not cfg.seed_round):
            levels = min(cfg.seeded_levels, cfg.levels)
            p, c = self._descend(costs, self._starts(pose, size, round_) + [tuple(seed)], dims, levels, cfg.levels - levels)
            if c / n_px <= cfg.seeded_max_cost:
                return p, c / n_px
        p, c = self._descend(costs, self._starts(pose, size, round_), dims, cfg.levels, 0)
        return p, c / n_px

    def _starts(self, pose: tuple[float, float, float], size: tuple[float, float, float], round_: bool) -> list:
        """Start candidates of the full search (all scored in one batch): the fit and, for
        boxes, the fit turned by each of ``start_yaws_deg``, each also shifted by +-(length -
        width) / 2 along its axes (a box turned by 90 deg about the face the camera sees moves
        by that much), so that a flipped or 45 deg-off fit does not trap the descent."""
        if round_:
            return [tuple(pose)]
        x, y, yaw = pose
        s = (size[0] - size[1]) / 2
        out = []
        for dy in self.config.start_yaws_deg:
            a = yaw + math.radians(dy)
            c, sn = math.cos(a), math.sin(a)
            for u, v in ((0, 0), (s, 0), (-s, 0), (0, s), (0, -s)):
                out.append((x + c * u - sn * v, y + sn * u + c * v, a))
        return out

    def _descend(self, costs, starts: list, dims: tuple[int, ...], levels: int, skip: int):
        """Coordinate descent, in lockstep (one batched cost call per move), from the best of
        ``starts`` and the best start of another heading (mod pi, > 20 deg away), so that a
        better initial cost of a wrong heading does not decide alone: ``levels`` step sizes,
        the first halved ``skip`` times from the configured step. Returns (pose, summed cost)."""
        cfg = self.config
        c0 = costs(starts)
        order = np.argsort(c0, kind="stable")
        pick = [int(order[0])]
        y0 = starts[pick[0]][2]
        for k in order[1:]:
            if abs(((starts[k][2] - y0) + math.pi / 2) % math.pi - math.pi / 2) > math.radians(20):
                pick.append(int(k))
                break
        best_p = [list(starts[k]) for k in pick]
        best_c = [float(c0[k]) for k in pick]
        step0 = [cfg.step_xy_m / 2 ** skip, cfg.step_xy_m / 2 ** skip, math.radians(cfg.step_yaw_deg) / 2 ** skip]
        nprobe = 2 * len(dims)
        for lev in range(levels):
            steps = [s / 2 ** lev for s in step0]
            active = list(range(len(best_p)))
            for _ in range(cfg.max_moves):  # best of the 2 x dims probes, until none is better
                probes = []
                for j in active:
                    for d in dims:
                        for sgn in (1.0, -1.0):
                            q = list(best_p[j])
                            q[d] += sgn * steps[d]
                            probes.append(q)
                c = costs(probes)
                still = []
                for i, j in enumerate(active):
                    k = int(np.argmin(c[i * nprobe:(i + 1) * nprobe]))
                    if c[i * nprobe + k] < best_c[j]:
                        best_p[j], best_c[j] = probes[i * nprobe + k], float(c[i * nprobe + k])
                        still.append(j)
                active = still
                if not active:
                    break
        j = int(np.argmin(best_c))
        return (best_p[j][0], best_p[j][1], best_p[j][2]), best_c[j]
