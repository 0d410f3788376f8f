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
(_Views.costs): numpy calls, not candidates, are what cost time here. The outline's edges
come from which faces of the solid face the camera (solids.py), the same lines as the
convex hull of the projected vertices (``solids.hull_edge_lines``, the reference).
Other objects of the class (``refine(..., others=...)``): the pixels their solids cover are
not compared, so a neighbour whose blob merges with this one's does not pull the fit.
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
from .costkernel import descend, outline_costs, warm_up
from .errors import ConfigError
from .solids import camera_matrix
from .solids import placed as _placed, prism_edges as _prism_edges, solid_faces as _solid_faces
from .solids import solid_vertices as _solid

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
    # ... for cylinders seen in clean images only (None: ``levels``): down to 2.5 mm steps (a
    # pedestrian's 12 cm box needs its centre within 4 cm; on noisy images finer steps follow the noise)
    clean_round_levels: int | None = 4
    max_moves: int = 16  # moves per step size (a cap; the descent stops when no probe is better)
    roi_margin_px: int = 5
    min_points: int = 3  # a camera takes part when it gave this many silhouette points
    cylinder_sides: int = 12
    band_px: int = 2  # pixels within this of the observed outline are compared
    start_yaws_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0)  # full search: start headings off the fit
    seed_round: bool = False  # seed cylinders too (off: a far pedestrian's depth is flat in the cost, a seed would lock the track's bias in)
    seeded_levels: int = 1  # with a track's prediction as seed: only the finest levels run
    seeded_max_cost: float = 0.25  # mean cost per pixel above which a seeded result is redone in full
    exclude_others: bool = True  # pixels where another fit of the class projects are not compared (merged blobs)
    exclude_margin_px: int = 1  # ... grown by this much
    explained_frac: float = 0.15  # an object keeping less than this share of its class pixels is a piece of the others

    def __post_init__(self) -> None:
        if (self.levels < 1 or self.max_moves < 1 or self.step_xy_m <= 0 or self.step_yaw_deg <= 0
                or self.seeded_levels < 1 or not self.start_yaws_deg or self.cylinder_sides < 3
                or (self.clean_round_levels is not None and self.clean_round_levels < 1)):
            raise ConfigError(f"bad refinement config {self}")


_BLOCKS: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # per (camera matrix, solid): projection basis, centre
_SOLIDS: dict[bytes, tuple] = {}  # per (solid, edges): the kernel's face and edge arrays


def _view_block(P: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One camera's projection basis of the solid (5 x 3V, ``_Views``) and its centre in
    base_link (P [c; 1] = 0); computed once per camera and solid."""
    key = P.tobytes() + base.tobytes()
    out = _BLOCKS.get(key)
    if out is None:
        A, B, Cz, D = (P[:, i] for i in range(4))
        vx, vy, vz = (base[:, i, None] for i in range(3))  # V x 1
        V = len(base)
        basis = np.stack([np.broadcast_to(A, (V, 3)), np.broadcast_to(B, (V, 3)),
                          A * vx + B * vy, B * vx - A * vy, Cz * vz + D]).reshape(5, V * 3)
        out = (basis, -np.linalg.solve(P[:, :3], P[:, 3]))
        if len(_BLOCKS) < 1024:
            _BLOCKS[key] = out
    return out


def _solid_arrays(base: np.ndarray, edges: tuple[np.ndarray, np.ndarray]) -> tuple:
    """(face normals F x 3, offsets F, first and second face of each edge E, orientation E,
    edge vertex indices i, j E) as the kernel takes them; computed once per solid."""
    key = base.tobytes() + edges[0].tobytes() + edges[1].tobytes()
    out = _SOLIDS.get(key)
    if out is None:
        N, O, faces, orient = _solid_faces(base, edges)
        f8, i8 = np.float64, np.int64
        out = (np.ascontiguousarray(N, dtype=f8), np.ascontiguousarray(O, dtype=f8),
               np.ascontiguousarray(faces[:, 0], dtype=i8), np.ascontiguousarray(faces[:, 1], dtype=i8),
               np.ascontiguousarray(orient, dtype=f8), np.ascontiguousarray(edges[0], dtype=i8),
               np.ascontiguousarray(edges[1], dtype=i8))
        if len(_SOLIDS) < 64:
            _SOLIDS[key] = out
    return out


class _Views:
    """All cameras' shares of one object: the informative pixels of each region of interest
    (centres u, v, all views concatenated, each view's range in ``ends``) and their target
    (1 = the class, 0 = background). One cost evaluation covers every view; each view's lines
    are evaluated on its own pixels.

    Projection of the solid (object-frame vertices ``base`` V x 3) at pose (x, y, yaw): with
    P = [A B Cz D] (columns), h_k = x A + y B + cos(yaw) U_k + sin(yaw) W_k + Z_k, where
    U_k = A vx_k + B vy_k, W_k = B vx_k - A vy_k, Z_k = Cz vz_k + D: one matmul per call.
    The per-camera basis and the solid's face arrays are computed once (``_view_block``,
    ``_solid_arrays``)."""

    def __init__(self, Ps: list[np.ndarray], pixels: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 edges: tuple[np.ndarray, np.ndarray], base: np.ndarray) -> None:
        blocks = [_view_block(P, base) for P in Ps]
        self.basis = np.stack([b[0] for b in blocks])  # nv x 5 x 3V
        # analytic silhouette: an edge is on the outline when exactly one of its two faces
        # faces the camera (camera centre c: P [c; 1] = 0)
        self.centres = np.stack([b[1] for b in blocks])  # nv x 3
        self.nv, self.V = len(Ps), len(base)
        self.edges = edges
        solid = _solid_arrays(base, edges)
        self.face_n, self.face_o, self.face1, self.face2, self.orient = solid[:5]
        u = np.concatenate([p[0] for p in pixels]).astype(np.float32)
        v = np.concatenate([p[1] for p in pixels]).astype(np.float32)
        self.uv1 = np.stack([u, v, np.ones_like(u)])  # 3 x N (the numpy reference's form)
        t = np.concatenate([p[2] for p in pixels]).astype(np.float32)
        self.sigma = 1.0 - 2.0 * t  # |clip(0.5 + d) - t| = clip(0.5 + sigma d) for t in {0, 1}
        self.n_px = len(u)
        self.ends = np.cumsum([0] + [len(p[0]) for p in pixels]).astype(np.int64)
        # the compiled kernel's inputs (costkernel.py)
        self._kernel_args = (self.basis, self.centres) + solid + (u, v, self.sigma, self.ends)

    @property
    def parts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per view: its pixels (3 x n_i) and signs (n_i) (``costs_numpy``)."""
        return [(np.ascontiguousarray(self.uv1[:, a:b]), self.sigma[a:b]) for a, b in zip(self.ends, self.ends[1:])]

    def costs(self, poses: np.ndarray) -> np.ndarray:
        """Per candidate pose (C x 3: x, y, yaw in base_link), the sum over the pixels of
        |coverage - target|; coverage = clip(0.5 + signed distance (px) of the pixel centre
        inside the projected convex silhouette, 0, 1) (a box-filtered edge). A candidate
        with a vertex behind a camera costs that view's every pixel. The compiled kernel
        (costkernel.py); ``costs_numpy`` is its reference."""
        return outline_costs(np.ascontiguousarray(poses, dtype=np.float64), *self._kernel_args)

    def costs_numpy(self, poses: np.ndarray) -> np.ndarray:
        """``costs`` in numpy (the reference of the compiled kernel; same arithmetic, some 60
        numpy calls per evaluation)."""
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
        coef = self._edge_lines(poses, uv).astype(np.float32)
        E = coef.shape[1]
        coef = coef.reshape(self.nv, C * E, 3)
        out = np.zeros(C)
        for i, (uv1, sigma) in enumerate(self.parts):  # each view's lines on its own pixels only
            d = (coef[i] @ uv1).reshape(C, E, -1).min(axis=1)  # C x n_i
            d *= sigma
            d += 0.5
            np.clip(d, 0.0, 1.0, out=d)
            # a candidate with a vertex behind the camera cannot be drawn there: every pixel
            # counts as wrong (it used to count as right, and near the car the descent walked
            # boxes behind the camera: a parked car 0.6 m off the front corner came out 9 cm wrong)
            out += np.where(ok[i], d.sum(axis=1, dtype=np.float64), float(len(sigma)))
        return out

    def _edge_lines(self, poses: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """(nv C) x E x 3 inward outline lines, as ``solids.hull_edge_lines``, from which faces
        face each camera (no vertex-against-line test): the camera centre in the object's
        frame against each face plane; the outline's edges are those between a front and a
        back face, oriented by the front one."""
        C = len(poses)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        dx = self.centres[:, 0, None] - poses[:, 0]  # nv x C
        dy = self.centres[:, 1, None] - poses[:, 1]
        q = np.empty((self.nv, C, 3))
        q[..., 0] = c * dx + s * dy
        q[..., 1] = c * dy - s * dx
        q[..., 2] = self.centres[:, 2, None]
        front = (q @ self.face_n.T) > self.face_o  # nv x C x F
        f1 = front[..., self.face1].reshape(self.nv * C, -1)
        on = f1 != front[..., self.face2].reshape(self.nv * C, -1)  # (nv C) x E
        uvf = uv.reshape(self.nv * C, self.V, 2)
        I, J = self.edges
        a = uvf[:, I]
        e = uvf[:, J] - a
        L = np.empty(e.shape[:2] + (3,))
        L[..., 0] = -e[..., 1]
        L[..., 1] = e[..., 0]
        L[..., 2] = e[..., 1] * a[..., 0] - e[..., 0] * a[..., 1]
        ln = np.hypot(L[..., 0], L[..., 1])
        on &= ln > 1e-6
        L *= (np.where(f1, -self.orient, self.orient) * on / np.maximum(ln, 1e-9))[..., None]
        L[..., 2] += np.where(on, 0.0, 1e6)
        if on.shape[1] > 16:  # many solid edges (cylinders): keep the outline's only
            E = max(int(on.sum(axis=1).max()), 1)
            order = np.argsort(~on, axis=1, kind="stable")[:, :E]
            L = np.take_along_axis(L, order[..., None], axis=1)
        return L


class SilhouetteRefiner:
    """Refines (x, y, yaw) of known-size objects against the per-camera class masks."""

    def __init__(self, cameras: tuple[CameraCalibration, ...], config: RefineConfig | None = None) -> None:
        self.config = config or RefineConfig()
        self.cameras = cameras
        self._P = [camera_matrix(c) for c in cameras]
        self._band = np.ones((2 * self.config.band_px + 1,) * 2, np.uint8)
        self._grow = np.ones((2 * self.config.exclude_margin_px + 1,) * 2, np.uint8)
        self.explained = False  # the last refine returned None because ``others`` explain the object's pixels
        warm_up()  # compiled (or loaded from numba's cache) now, not in the first frame's time

    def _views(self, verts: np.ndarray, cams: list[int], masks: list, labels: list,
               edges: tuple[np.ndarray, np.ndarray], base: np.ndarray,
               others: list[np.ndarray] = ()) -> _Views | None:
        cfg = self.config
        Ps, pixels = [], []
        counts = [0, 0]  # the object's class pixels (care) before and after excluding the others
        self.explained = False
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
            excl = None
            for ov in others:  # other objects of the class (their blobs may merge with this one)
                ho = ov @ P[:, :3].T + P[:, 3]
                if (ho[:, 2] <= 1e-3).any():
                    continue
                uo = ho[:, :2] / ho[:, 2:3] - (x0, y0)
                if (uo[:, 0].max() < -1 or uo[:, 1].max() < -1 or uo[:, 0].min() > x1 - x0
                        or uo[:, 1].min() > y1 - y0):
                    continue
                if excl is None:
                    excl = np.zeros_like(sil)
                cv2.fillConvexPoly(excl, cv2.convexHull(np.rint(uo * 16).astype(np.int32)), 1, cv2.LINE_8, 4)
            lut = np.zeros(int(lab.max()) + 1, bool)
            lut[lab[sil > 0]] = True
            lut[0] = False
            target = lut[lab]
            care = care_all[y0:y1, x0:x1] & (target | (lab == 0))
            n_own = int(np.count_nonzero(care & target))
            if excl is not None:
                if cfg.exclude_margin_px > 0:
                    excl = cv2.dilate(excl, self._grow)
                care &= excl == 0
            counts[0] += n_own
            counts[1] += int(np.count_nonzero(care & target)) if excl is not None else n_own
            # only a band around the observed outline carries information near the optimum
            t8 = target.view(np.uint8)
            k = self._band
            care &= cv2.dilate(t8, k) > cv2.erode(t8, k, borderType=cv2.BORDER_REPLICATE)
            vv, uu = np.nonzero(care)
            if len(uu):
                Ps.append(P)
                pixels.append(((uu + x0).astype(np.float32), (vv + y0).astype(np.float32), target[vv, uu]))
        self.explained = counts[0] > 0 and counts[1] < cfg.explained_frac * counts[0]
        if self.explained:
            return None
        if not Ps:
            return None
        return _Views(Ps, pixels, edges, base)  # (the solid's faces are computed once: _solid_arrays)

    def refine(self, pose: tuple[float, float, float], size: tuple[float, float, float], round_: bool,
               cams: list[int], masks: list, labels: list, *, seed: tuple[float, float, float] | None = None,
               others: list[tuple[float, float, float]] = (), starts: list[tuple[float, float, float]] = (),
               clean: bool = False) -> tuple[tuple[float, float, float], float] | None:
        """Best (x, y, yaw) in base_link and its mean cost per compared pixel (0 = a perfect
        match, 1 = all wrong), or None when no camera view is usable.

        ``masks[ci]`` = (class mask H x W bool, care mask H x W bool) of camera ci (or (None, None));
        ``labels[ci]`` = connected-component labels of the class mask. Without ``seed`` the
        descent starts from the start grid around ``pose`` (``_starts``) with the full
        schedule. With ``seed`` (a track's predicted pose in base_link; boxes only unless
        ``seed_round``) the grid plus ``seed`` start a short descent (``seeded_levels`` finest
        levels); if that ends above ``seeded_max_cost`` the full schedule runs as without.
        ``others``: poses (base_link) of the other objects of the class this frame; with
        ``exclude_others`` the pixels their solids cover are not compared (a neighbour whose
        blob merges with this one's does not pull the fit). ``starts``: more start poses, scored
        with the start grid (the best of all begins the descent). ``clean``: every camera's
        image is noise-free (the detector's estimate); a cylinder then descends through
        ``clean_round_levels`` step sizes (down to 2.5 mm: a far pedestrian's 12 cm box needs
        its centre within 4 cm; on noisy images the finer steps follow the noise)."""
        cfg = self.config
        length, width, height = size
        base = _solid(length, width, height, round_, cfg.cylinder_sides)

        verts = _placed(base, pose)
        ov = [_placed(base, o) for o in others] if cfg.exclude_others else []
        views = self._views(verts, cams, masks, labels, _prism_edges(len(base) // 2), base, ov)
        if views is None:
            return None
        n_px = max(views.n_px, 1)

        dims = (0, 1) if round_ else (0, 1, 2)
        all_levels = cfg.clean_round_levels if round_ and clean and cfg.clean_round_levels else cfg.levels
        if seed is not None and not (round_ and not cfg.seed_round):
            levels = min(cfg.seeded_levels, all_levels)
            p, c = self._descend(views, self._starts(pose, size, round_) + [tuple(seed)] + list(starts), dims, levels,
                                 all_levels - levels)
            if c / n_px <= cfg.seeded_max_cost:
                return p, c / n_px
        p, c = self._descend(views, self._starts(pose, size, round_) + list(starts), dims, all_levels, 0)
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

    def _descend(self, views: _Views, starts: list, dims: tuple[int, ...], levels: int, skip: int):
        """Coordinate descent, in lockstep (one batched cost call per move), from the best of
        ``starts`` and the best start of another heading (mod pi, > 20 deg away), so that a
        better initial cost of a wrong heading does not decide alone: ``levels`` step sizes,
        the first halved ``skip`` times from the configured step. Returns (pose, summed cost).
        Each move's probes are one batched cost evaluation; the loop itself is compiled
        (costkernel.descend: in Python, its list building and per-move conversions grew with
        the descent run to convergence; compiled, with the per-camera arrays cached, h went
        0.89x on normal)."""
        cfg = self.config
        step0 = np.array([cfg.step_xy_m, cfg.step_xy_m, math.radians(cfg.step_yaw_deg)]) / 2 ** skip
        p, c = descend(np.asarray(starts, dtype=np.float64).reshape(-1, 3), np.asarray(dims, dtype=np.int64), step0,
                       levels, cfg.max_moves, math.radians(20), *views._kernel_args)
        return (float(p[0]), float(p[1]), float(p[2])), float(c)
