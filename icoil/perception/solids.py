"""The known solids of h's silhouette refinement (refine.py): vertices, edges, faces, and
the outline of their projection as inward edge lines. Pure geometry, numpy only.

A solid is a convex prism in its own frame (x along the length, z up from the ground): a box
of the class's size, or a cylinder as an n-gon prism; vertices V x 3, bottom ring then top
ring. Projected into an image, its outline is made of projected solid edges; an edge line
(a, b, c) gives a u + b v + c = signed distance (px) of a pixel centre inside that edge."""

from __future__ import annotations

import math

import numpy as np

from .calibration import CameraCalibration

__all__ = ["camera_matrix", "solid_vertices", "placed", "prism_edges", "solid_faces", "hull_edge_lines"]


def camera_matrix(cam: CameraCalibration) -> np.ndarray:
    """3x4 projection base_link -> homogeneous pixel coordinates."""
    T = np.linalg.inv(cam.T_base_cam)
    return cam.K @ T[:3, :]


def solid_vertices(length: float, width: float, height: float, round_: bool, sides: int) -> np.ndarray:
    """Vertices (N x 3) of the solid in its own frame (x along the length, z up from the ground)."""
    if round_:
        a = np.linspace(0, 2 * math.pi, sides, endpoint=False)
        ring = np.stack([np.cos(a) * width / 2, np.sin(a) * width / 2], axis=1)
    else:
        ring = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float) * (length / 2, width / 2)
    n = len(ring)
    z = np.zeros((n, 1))
    return np.concatenate([np.hstack([ring, z]), np.hstack([ring, z + height])])


def placed(base: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """The solid's vertices (V x 3) at ``pose`` (x, y, yaw) in base_link."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    v = base.copy()
    v[:, 0] = pose[0] + c * base[:, 0] - s * base[:, 1]
    v[:, 1] = pose[1] + s * base[:, 0] + c * base[:, 1]
    return v


def prism_edges(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex index pairs (i, j) of the edges of an n-gon prism (bottom ring 0..n-1, top n..2n-1)."""
    k = np.arange(n)
    i = np.concatenate([k, n + k, k])
    j = np.concatenate([(k + 1) % n, n + (k + 1) % n, n + k])
    return i, j


def solid_faces(base: np.ndarray, edges: tuple[np.ndarray, np.ndarray]):
    """Faces of the convex prism ``base`` (V x 3, bottom ring then top ring): outward normals
    F x 3 and offsets F (n . p <= offset inside), the two faces of each edge (E x 2) and each
    edge's orientation (E: +1 when i -> j runs counter-clockwise around its first face seen
    from outside, else -1)."""
    n = len(base) // 2
    ring = base[:n, :2]
    normals, offsets, cents = [], [], []
    for k in range(n):  # side k: between ring vertices k and k + 1
        a, b = ring[k], ring[(k + 1) % n]
        nrm = np.array([b[1] - a[1], a[0] - b[0], 0.0])
        nrm /= np.linalg.norm(nrm)
        c = np.array([(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, base[n, 2] / 2])
        if nrm @ (c - np.r_[ring.mean(axis=0), c[2]]) < 0:
            nrm = -nrm
        normals.append(nrm)
        offsets.append(float(nrm @ c))
        cents.append(c)
    top = base[n:].mean(axis=0)
    bot = base[:n].mean(axis=0)
    normals += [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    offsets += [float(top[2]), float(-bot[2])]
    cents += [top, bot]
    N, O, Cn = np.array(normals), np.array(offsets), np.array(cents)
    I, J = edges
    faces = np.zeros((len(I), 2), int)
    orient = np.zeros(len(I))
    for e, (i, j) in enumerate(zip(I, J)):
        on = np.flatnonzero((np.abs(N @ base[i] - O) < 1e-9) & (np.abs(N @ base[j] - O) < 1e-9))
        faces[e] = on[:2]
        d = base[j] - base[i]
        orient[e] = 1.0 if np.cross(N[on[0]], d) @ (Cn[on[0]] - base[i]) > 0 else -1.0
    return N, O, faces, orient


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
