"""h and the tracker on frames rendered by the twin (several seeds and levels)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icoil.perception.detector import PEDESTRIAN, ObstacleDetector
from icoil.perception.metrics import match, oriented_iou
from icoil.perception.tracker import Tracker
from twin.sim import TwinSim
from twin.vehicle import DriveCommand

from .frames import drive_frames, pose_of, rig_of

NEAR_M = 2.0


def _near(pose, g) -> bool:
    lx, ly = pose.to_local(np.array([[g.x_m, g.y_m]]))[0]
    return math.hypot(max(-0.05 - lx, 0.0, lx - 0.41), max(abs(ly) - 0.145, 0.0)) <= NEAR_M


@pytest.fixture(scope="module")
def sim():
    with TwinSim() as s:
        yield s


@pytest.mark.parametrize("level,seed", [("easy", 1), ("normal", 3), ("normal", 6)])
def test_detector_finds_near_objects_with_small_centre_error(sim, level, seed):
    det, errs, found, total, fp = None, [], 0, 0, 0
    for fr, pose, gt, counts in drive_frames(sim, level, seed, 24, every=4):
        det = det or ObstacleDetector(rig_of(fr))
        ds = det.detect({n: f.rgb for n, f in fr.items()}, pose)
        for d in ds:  # the ego car itself (red parts in the front camera) is never an obstacle
            assert math.hypot(d.base_x_m - 0.18, d.base_y_m) > 0.3
        near = [g for g in gt if counts.get(g.object_id, 0) >= 20 and _near(pose, g)]
        for g in near:
            total += 1
            e = min((math.hypot(d.x_m - g.x_m, d.y_m - g.y_m) for d in ds if d.class_id == g.kind), default=math.inf)
            if e <= 0.10:
                found += 1
                errs.append(e)
        fp += sum(1 for d in ds if min((math.hypot(d.x_m - g.x_m, d.y_m - g.y_m) for g in gt), default=9) > 0.3)
    assert total >= 5
    # measured: 7/7, 20/24, 9/17 within 10 cm (benchmarks/bench_perception.py has the full scores)
    assert found / total >= 0.5, (found, total)
    assert np.median(errs) <= 0.05
    assert fp <= 0.5 * total, (fp, total)


def test_detections_carry_both_frames_consistently(sim):
    for fr, pose, gt, counts in drive_frames(sim, "normal", 3, 1):
        ds = ObstacleDetector(rig_of(fr)).detect({n: f.rgb for n, f in fr.items()}, pose)
        assert ds
        for d in ds:
            assert pose.to_world(np.array([[d.base_x_m, d.base_y_m]]))[0] == pytest.approx([d.x_m, d.y_m])
            assert 0 < d.score <= 1 and d.length_m > 0 and d.width_m > 0


def test_oriented_iou_and_matching():
    a = (0.0, 0.0, 0.0, 0.46, 0.29)
    assert oriented_iou(a, a) == pytest.approx(1.0)
    assert oriented_iou(a, (0.0, 0.0, math.pi, 0.46, 0.29)) == pytest.approx(1.0, abs=1e-6)
    assert oriented_iou(a, (5.0, 0.0, 0.0, 0.46, 0.29)) == 0.0
    half = oriented_iou(a, (0.23, 0.0, 0.0, 0.46, 0.29))
    assert half == pytest.approx(1 / 3, abs=1e-3)
    ms = match([a, (1.0, 1.0, 0.0, 0.2, 0.2)], [(1.01, 1.0, 0.0, 0.2, 0.2), (0.02, 0.0, 0.0, 0.46, 0.29)])
    assert sorted((m.truth, m.detection) for m in ms) == [(0, 1), (1, 0)]


def test_tracker_ids_are_stable_and_a_walking_pedestrian_velocity_is_estimated(sim):
    """The car stands; pedestrians walk at 0.10-0.20 m/s along y. 50 frames (2.5 s)."""
    from twin.scenarios import make_scenario
    sim.reset(make_scenario("normal", 3))
    tracker, det = Tracker(), None
    ids_seen: dict[int, set[int]] = {}
    last = None
    for k in range(50):
        fr = sim.render()
        det = det or ObstacleDetector(rig_of(fr))
        pose = pose_of(sim)
        tracks = tracker.update(sim.sim_time_ns, det.detect({n: f.rgb for n, f in fr.items()}, pose))
        gt = sim.objects(include_walls=False)
        for t in tracks:
            g = min(gt, key=lambda o: math.hypot(o.x_m - t.x_m, o.y_m - t.y_m))
            if math.hypot(g.x_m - t.x_m, g.y_m - t.y_m) < 0.15 and k >= 5:
                ids_seen.setdefault(g.object_id, set()).add(t.track_id)
        last = (tracks, gt, pose)
        sim.set_command(DriveCommand(brake=1.0))
        sim.step()
    tracks, gt, pose = last
    assert ids_seen, "nothing tracked"
    assert all(len(v) == 1 for v in ids_seen.values()), ids_seen  # one id per object throughout
    checked = 0
    for g in gt:
        if g.kind != PEDESTRIAN or not _near(pose, g):
            continue
        t = min(tracks, key=lambda t: math.hypot(g.x_m - t.x_m, g.y_m - t.y_m))
        assert math.hypot(t.vx_mps - g.vx_mps, t.vy_mps - g.vy_mps) < 0.06, (t, g)
        checked += 1
    assert checked >= 1


def test_tracker_core_coasts_and_resets():
    from icoil.perception.detector import Detection
    tr = Tracker()

    def d(x, y):
        return Detection(class_id="pedestrian", score=0.9, x_m=x, y_m=y, yaw_rad=0.0, base_x_m=x, base_y_m=y,
                         base_yaw_rad=0.0, length_m=0.12, width_m=0.12)
    dt = 50_000_000
    for k in range(40):
        out = tr.update(k * dt, [d(0.01 * k, 0.0), d(1.0, 1.0)])
    assert len(out) == 2 and {t.track_id for t in out} == {1, 2}
    mover = next(t for t in out if t.track_id == 1)
    assert mover.vx_mps == pytest.approx(0.2, abs=0.01) and abs(mover.vy_mps) < 0.01
    out = tr.update(40 * dt, [])
    assert len(out) == 2 and all(t.misses == 1 for t in out)  # coasting
    for k in range(41, 48):
        out = tr.update(k * dt, [])
    assert out == []
    tr.update(10 * dt, [d(0, 0)])  # time went back: reset, new ids
    assert [t.track_id for t in tr.tracks()] == [3]


def test_silhouette_refinement_recovers_a_far_parked_car_pose(sim):
    """Twin frames: started 6 cm and 12 deg off, the refiner returns near the true pose of a
    parked car 1-2.4 m away (the case the contact-point fit gets wrong)."""
    from icoil.perception.detector import PARKED_CAR
    checked = 0
    for fr, pose, gt, counts in drive_frames(sim, "easy", 0, 30, every=10):
        det = ObstacleDetector(rig_of(fr))
        det.detect({n: f.rgb for n, f in fr.items()}, pose)
        for g in gt:
            lx, ly = pose.to_local(np.array([[g.x_m, g.y_m]]))[0]
            if g.kind != PARKED_CAR or not 1.0 <= math.hypot(lx - 0.18, ly) <= 2.4 or counts.get(g.object_id, 0) < 40:
                continue
            lyaw = g.yaw_rad - pose.yaw
            out = det._refiner.refine((lx + 0.04, ly - 0.045, lyaw + math.radians(12)), (0.46, 0.29, 0.12), False,
                                      [0, 1, 2, 3], det._masks[PARKED_CAR], det._labels[PARKED_CAR])
            if out is None:
                continue
            (x, y, yaw), _ = out
            assert math.hypot(x - lx, y - ly) < 0.05, (x, y, lx, ly)
            assert abs(((yaw - lyaw) + math.pi / 2) % math.pi - math.pi / 2) < math.radians(10)
            checked += 1
    assert checked >= 2
