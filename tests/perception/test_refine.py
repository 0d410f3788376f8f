"""The silhouette refinement's geometry and its handling of merged blobs, on the twin's
published camera calibration (masks drawn by projecting known solids)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from icoil.perception.refine import RefineConfig, SilhouetteRefiner, _Views
from icoil.perception.solids import camera_matrix, hull_edge_lines, placed, prism_edges, solid_vertices
from twin.scenarios import make_scenario
from twin.sim import TwinSim

from .frames import rig_of

CAR = (0.46, 0.29, 0.12)


@pytest.fixture(scope="module")
def rig():
    with TwinSim() as sim:
        sim.reset(make_scenario("easy", 0))
        return rig_of(sim.render())


def _draw(cam, solids) -> np.ndarray:
    """H x W bool: the union of the projected (convex) solids, each V x 3 in base_link."""
    P = camera_matrix(cam)
    m = np.zeros((cam.height_px, cam.width_px), np.uint8)
    for v in solids:
        h = v @ P[:, :3].T + P[:, 3]
        uv = h[:, :2] / h[:, 2:3]
        cv2.fillConvexPoly(m, cv2.convexHull(np.rint(uv * 16).astype(np.int32)), 1, cv2.LINE_8, 4)
    return m.astype(bool)


def test_outline_from_facing_faces_equals_the_convex_hull_of_the_projection(rig):
    """The cost's outline lines (which faces face the camera) are those of the hull test
    (every vertex on one side of an edge's line): the same distance field on every pixel."""
    rng = np.random.default_rng(1)
    for round_, size in ((False, CAR), (True, (0.12, 0.12, 0.18))):
        base = solid_vertices(*size, round_, 12)
        edges = prism_edges(len(base) // 2)
        for ci, cam in enumerate(rig.cameras):
            axis = cam.T_base_cam[:3, 2]  # optical axis in base_link
            d = axis[:2] / np.linalg.norm(axis[:2])
            poses = np.array([(*(cam.origin_m[:2] + d * rng.uniform(0.5, 2.5) + rng.normal(0, 0.3, 2)),
                               rng.uniform(-math.pi, math.pi)) for _ in range(30)])
            v, u = np.mgrid[0:cam.height_px:4, 0:cam.width_px:4]
            px = (u.ravel().astype(np.float32), v.ravel().astype(np.float32), np.zeros(u.size, bool))
            views = _Views([camera_matrix(cam)], [px], edges, base)
            k = np.column_stack([poses[:, :2], np.cos(poses[:, 2]), np.sin(poses[:, 2]), np.ones(len(poses))])
            h = (k @ views.basis).reshape(1, len(poses), views.V, 3)
            ok = (h[..., 2] > 1e-3).all(axis=2)[0]
            uv = h[..., :2] / np.maximum(h[..., 2:3], 1e-3)
            ours = views._edge_lines(poses, uv)
            ref = hull_edge_lines(uv.reshape(len(poses), views.V, 2), edges)
            uv1 = views.uv1.astype(float)
            for c in np.flatnonzero(ok):
                assert np.allclose((ours[c] @ uv1).min(axis=0), (ref[c] @ uv1).min(axis=0), atol=1e-6), (ci, c)


def test_a_neighbour_whose_blob_merges_does_not_pull_the_fit(rig):
    """Two parked cars side by side ahead-right (neighbouring slots), the farther one's blob
    merged with the nearer's in the front image: refined with the nearer one as ``others``,
    the farther car comes back to its pose from a start 6 cm and 10 deg off (measured: 1 cm,
    2 deg); comparing all pixels, its neighbour's pull it 10 cm away."""
    front = next(i for i, c in enumerate(rig.cameras) if c.name == "front")
    cam = rig.cameras[front]
    base = solid_vertices(*CAR, False, 12)
    near, far = (1.2, -0.5, math.pi / 2), (1.2, -1.0, math.pi / 2)
    mask = _draw(cam, [placed(base, near), placed(base, far)])
    n, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    assert n == 2, "the two cars' blobs must merge for this test"
    masks = [(None, None)] * len(rig.cameras)
    labs = [None] * len(rig.cameras)
    masks[front] = (mask, np.ones_like(mask))
    labs[front] = labels
    ref = SilhouetteRefiner(rig.cameras, RefineConfig())
    start = (far[0] - 0.04, far[1] + 0.045, far[2] + math.radians(10))
    (x, y, yaw), cost = ref.refine(start, CAR, False, [front], masks, labs, others=[near])
    assert math.hypot(x - far[0], y - far[1]) < 0.03 and abs(yaw - far[2]) < math.radians(4), (x, y, yaw)
    assert cost < 0.1
    (x0, y0, _), cost0 = ref.refine(start, CAR, False, [front], masks, labs)
    assert math.hypot(x0 - far[0], y0 - far[1]) > 0.05 and cost0 > cost  # all pixels compared
    # an object whose pixels the others cover entirely is reported as explained (a piece of them)
    assert ref.refine(near, CAR, False, [front], masks, labs, others=[near]) is None and ref.explained


def test_the_compiled_cost_equals_the_numpy_reference_on_twin_frames(monkeypatch):
    """Every refinement of the detector on twin frames (normal level: cars and pedestrians,
    one and several views): its start poses, candidates scattered around them and one standing
    on a camera (a vertex behind it: the view's every pixel counts) score the same with the
    compiled kernel (costkernel.py) as with the numpy reference: only float32 rounding order
    differs (measured: at most 1.3e-4 on sums of tens to hundreds). And the compiled descent
    ends where no probe of its last step is better and no worse than its best start."""
    from icoil.perception.detector import ObstacleDetector
    from icoil.perception.tracker import Tracker

    from .frames import drive_frames

    seen = []
    orig = SilhouetteRefiner._descend

    def record(self, views, starts, dims, levels, skip):
        out = orig(self, views, starts, dims, levels, skip)
        seen.append((self, views, np.array(starts, float), dims, levels, skip, out))
        return out

    monkeypatch.setattr(SilhouetteRefiner, "_descend", record)
    rng = np.random.default_rng(3)
    with TwinSim() as sim:
        det = trk = None
        for fr, pose, _, _ in drive_frames(sim, "normal", 0, 40, every=2):
            if det is None:
                det, trk = ObstacleDetector(rig_of(fr)), Tracker()
            stamp = sim.sim_time_ns
            trk.update(stamp, det.detect({n: f.rgb for n, f in fr.items()}, pose, trk.predict(stamp)))
    assert len(seen) > 30
    assert {v.V for _, v, *_ in seen} == {8, 24}, "boxes and cylinders"
    assert max(v.nv for _, v, *_ in seen) >= 2, "an object seen by two cameras"
    behind = same = 0
    cfg = seen[0][0].config
    uncapped = SilhouetteRefiner(seen[0][0].cameras, dataclasses.replace(cfg, max_moves=100_000))
    for _, views, starts, dims, levels, skip, (p, c) in seen:
        more = starts[:1] + rng.normal(0, [0.1, 0.1, 0.5], (8, 3))
        on_camera = np.array([[*views.centres[0][:2], 0.0]])  # the first view's camera inside the solid
        cand = np.concatenate([starts, more, on_camera])
        a, b = views.costs(cand), views.costs_numpy(cand)
        assert np.allclose(a, b, rtol=1e-5, atol=1e-3), np.abs(a - b).max()
        if views.nv == 1:
            assert a[-1] == views.n_px
            behind += 1
        # the descent: no worse than its best start; without the cap on moves it ends where no
        # probe of its finest step is better, and the default cap (16) seldom cuts it short
        assert c <= a[:len(starts)].min() and c == pytest.approx(views.costs(np.array([p]))[0])
        pu, cu = orig(uncapped, views, starts, dims, levels, skip)  # (not the recording wrapper)
        fine = np.array([cfg.step_xy_m, cfg.step_xy_m, math.radians(cfg.step_yaw_deg)]) / 2 ** (skip + levels - 1)
        probes = np.array([np.add(pu, sgn * fine[d] * np.eye(3)[d]) for d in dims for sgn in (1, -1)])
        assert views.costs(probes).min() >= cu and cu <= c
        same += int(np.allclose(p, pu))
    assert behind > 10
    assert same >= 0.9 * len(seen), (same, len(seen))
