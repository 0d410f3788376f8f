"""The silhouette refinement's cost evaluation (refine.py, ``_Views.costs``) and its
coordinate descent (``SilhouetteRefiner._descend``) compiled with numba.

One call scores C candidate poses of one solid against every camera view that sees it: per
view, the solid's vertices are projected (the per-view basis of ``_Views``), the outline's
edges are those between a face that faces the camera and one that does not (the camera
centre in the object's frame against each face plane, solids.py), each outline edge becomes
an inward line, and each compared pixel costs clip(0.5 + sigma * min over the lines, 0, 1)
(sigma = 1 - 2 target). A candidate with a vertex behind a camera costs that view's every
pixel.

The numpy version (``_Views.costs_numpy``) is the reference: it takes some 60 numpy calls per
evaluation, and at these sizes (6-20 candidates, a few hundred pixels per view) their
per-call overhead, not the arithmetic, was the refinement's time (docs/perception.md,
session 13). The kernel does the same arithmetic in the same precision (the lines in float64
rounded to float32, the pixels' distances in float32, the sums in float64); it differs from
the reference only in the order of float32 roundings (BLAS's), which the tests bound.

``descend`` is the refinement's search loop around it (the start pick, the probes of each
move, the step halving); in Python its list building and per-move conversions grew with
the descent run to convergence (compiled, with refine.py's per-camera arrays cached: h 0.89x
on normal).

Compiled on first use and cached on disk (``cache=True``: beside this file, or numba's
user cache dir where that is not writable); ``warm_up`` compiles (or loads) both ahead of
the first frame.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["outline_costs", "descend", "warm_up"]


@numba.njit(cache=True, nogil=True)
def outline_costs(poses, basis, centres, face_n, face_o, face1, face2, orient, edge_i, edge_j,
                  u, v, sigma, ends):
    """Summed |coverage - target| per candidate.

    poses C x 3 (x, y, yaw in base_link); basis nv x 5 x 3V (``_Views.basis``); centres nv x 3
    (camera centres in base_link); face_n F x 3, face_o F (solids.solid_faces); face1, face2,
    orient E (the faces of each edge, its orientation); edge_i, edge_j E (vertex indices);
    u, v, sigma N float32 (all views' compared pixels, concatenated); ends nv + 1 (view i's
    pixels are ends[i]:ends[i + 1]). Returns C float64."""
    C = poses.shape[0]
    nv = basis.shape[0]
    V = basis.shape[2] // 3
    F = face_n.shape[0]
    E = edge_i.shape[0]
    out = np.zeros(C)
    uvx = np.empty(V)
    uvy = np.empty(V)
    front = np.empty(F, np.bool_)
    lines = np.empty((E, 3), np.float32)
    dist = np.empty(ends[-1] - ends[0], np.float32)
    for c in range(C):
        px, py, yaw = poses[c, 0], poses[c, 1], poses[c, 2]
        co, sn = np.cos(yaw), np.sin(yaw)
        k = (px, py, co, sn, 1.0)
        for i in range(nv):
            lo, hi = ends[i], ends[i + 1]
            # projection (h = k @ basis[i]); a vertex behind the camera: every pixel wrong
            behind = False
            for w in range(V):
                hx = 0.0
                hy = 0.0
                hz = 0.0
                for j in range(5):
                    hx += k[j] * basis[i, j, 3 * w]
                    hy += k[j] * basis[i, j, 3 * w + 1]
                    hz += k[j] * basis[i, j, 3 * w + 2]
                if hz <= 1e-3:
                    behind = True
                    break
                uvx[w] = hx / hz
                uvy[w] = hy / hz
            if behind:
                out[c] += hi - lo
                continue
            # which faces face the camera (its centre in the object's frame)
            dx = centres[i, 0] - px
            dy = centres[i, 1] - py
            q0 = co * dx + sn * dy
            q1 = co * dy - sn * dx
            q2 = centres[i, 2]
            for f in range(F):
                front[f] = q0 * face_n[f, 0] + q1 * face_n[f, 1] + q2 * face_n[f, 2] > face_o[f]
            # outline edges as inward lines (float64, rounded to float32 as the reference)
            n_on = 0
            for e in range(E):
                f1 = front[face1[e]]
                if f1 == front[face2[e]]:
                    continue
                a0, a1 = uvx[edge_i[e]], uvy[edge_i[e]]
                e0, e1 = uvx[edge_j[e]] - a0, uvy[edge_j[e]] - a1
                ln = np.hypot(e1, e0)
                if ln <= 1e-6:
                    continue
                s = (-orient[e] if f1 else orient[e]) / ln
                lines[n_on, 0] = np.float32(-e1 * s)
                lines[n_on, 1] = np.float32(e0 * s)
                lines[n_on, 2] = np.float32((e1 * a0 - e0 * a1) * s)
                n_on += 1
            n_px = hi - lo
            d = dist[:n_px]
            d[:] = np.float32(1e6)  # no outline edge: always inside (the reference's padding rows)
            for e in range(n_on):
                l0, l1, l2 = lines[e, 0], lines[e, 1], lines[e, 2]
                for p in range(n_px):
                    t = l0 * u[lo + p] + l1 * v[lo + p] + l2
                    d[p] = min(d[p], t)
            total = 0.0
            for p in range(n_px):
                t = d[p] * sigma[lo + p] + np.float32(0.5)
                total += min(max(t, np.float32(0.0)), np.float32(1.0))
            out[c] += total
    return out


@numba.njit(cache=True, nogil=True)
def descend(starts, dims, step0, levels, max_moves, min_sep_rad, basis, centres, face_n, face_o, face1, face2,
            orient, edge_i, edge_j, u, v, sigma, ends):
    """Coordinate descent of ``outline_costs`` (refine.py ``SilhouetteRefiner._descend``, which
    documents it): all ``starts`` (S x 3) scored; from the best one and the best one whose
    heading differs by more than ``min_sep_rad`` (mod pi), ``levels`` step sizes (``step0`` 3,
    halved after each), at each up to ``max_moves`` moves to the best of the 2 x len(dims)
    probes while one is better. Returns (pose 3, summed cost)."""
    args = (basis, centres, face_n, face_o, face1, face2, orient, edge_i, edge_j, u, v, sigma, ends)
    c0 = outline_costs(starts, *args)
    order = np.argsort(c0, kind="mergesort")
    pick = [order[0]]
    y0 = starts[order[0], 2]
    for n in range(1, len(order)):
        k = order[n]
        if abs(((starts[k, 2] - y0) + np.pi / 2) % np.pi - np.pi / 2) > min_sep_rad:
            pick.append(k)
            break
    m = len(pick)
    best_p = np.empty((m, 3))
    best_c = np.empty(m)
    for j in range(m):
        best_p[j] = starts[pick[j]]
        best_c[j] = c0[pick[j]]
    nd = len(dims)
    nprobe = 2 * nd
    active = np.ones(m, np.bool_)
    probes = np.empty((m * nprobe, 3))
    steps = np.empty(3)
    for lev in range(levels):
        for d in range(3):
            steps[d] = step0[d] / 2 ** lev
        active[:] = True
        for _ in range(max_moves):
            ids = np.flatnonzero(active)
            if len(ids) == 0:
                break
            n = 0
            for j in ids:
                for d in dims:
                    for sgn in (1.0, -1.0):
                        probes[n] = best_p[j]
                        probes[n, d] += sgn * steps[d]
                        n += 1
            c = outline_costs(probes[:n], *args)
            for i in range(len(ids)):
                j = ids[i]
                k = i * nprobe + np.argmin(c[i * nprobe:(i + 1) * nprobe])
                if c[k] < best_c[j]:
                    best_p[j] = probes[k]
                    best_c[j] = c[k]
                else:
                    active[j] = False
    j = np.argmin(best_c)
    return best_p[j].copy(), best_c[j]


def warm_up() -> None:
    """Compiles (or loads from the cache) the kernels for the dtypes ``_Views`` passes."""
    f8, f4, i8 = np.float64, np.float32, np.int64
    views = (np.zeros((1, 5, 3), f8), np.zeros((1, 3), f8), np.zeros((1, 3), f8), np.zeros(1, f8),
             np.zeros(1, i8), np.zeros(1, i8), np.zeros(1, f8), np.zeros(1, i8), np.zeros(1, i8),
             np.zeros(1, f4), np.zeros(1, f4), np.zeros(1, f4), np.zeros(2, i8))
    outline_costs(np.zeros((1, 3), f8), *views)
    descend(np.zeros((1, 3), f8), np.zeros(1, i8), np.ones(3, f8), 1, 1, 0.1, *views)
