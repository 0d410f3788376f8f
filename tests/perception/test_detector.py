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


def test_detector_on_hard_level_frames_balances_and_closes_the_noisy_masks(sim):
    """Hard-level images (colour shift, blur, pixel noise): seed 5, 6 frames. Measured: 18/24
    near objects within 10 cm and no false box; without the white balance and mask closing
    (DetectorConfig(colours=ColourRules(floor_rgb=None), close_px=0)) 12/24 and 4 false."""
    det, found, total, fp = None, 0, 0, 0
    for fr, pose, gt, counts in drive_frames(sim, "hard", 5, 24, every=4):
        det = det or ObstacleDetector(rig_of(fr))
        ds = det.detect({n: f.rgb for n, f in fr.items()}, pose)
        for g in (g for g in gt if counts.get(g.object_id, 0) >= 20 and _near(pose, g)):
            total += 1
            found += min((math.hypot(d.x_m - g.x_m, d.y_m - g.y_m) for d in ds if d.class_id == g.kind),
                         default=math.inf) <= 0.10
        fp += sum(1 for d in ds if min((math.hypot(d.x_m - g.x_m, d.y_m - g.y_m) for g in gt), default=9) > 0.3)
    assert total >= 12
    assert found / total >= 0.65 and fp <= 2, (found, total, fp)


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


def test_refinement_of_a_parked_car_reaching_behind_a_camera_stays_on_it(sim):
    """The car 0.6 m from a parked car off its front-right corner (hard validation seed 520,
    images without noise): the parked car reaches behind the front and right cameras' image
    planes. A candidate pose with a vertex behind a camera used to cost 0 in that view, and
    the refinement walked the box 9 cm off (toward the car); now such a pose costs the
    view's every pixel and the box stays within 2 cm."""
    import dataclasses

    from icoil.perception.detector import PARKED_CAR
    from twin.scenarios import make_scenario

    sc = make_scenario("hard", 520)
    sim.reset(dataclasses.replace(sc, image_noise=False, start_pose=(-0.549, 0.106, -0.526)))
    fr = sim.render()
    pose = pose_of(sim)
    car = min((g for g in sim.objects(include_walls=False) if g.kind == PARKED_CAR),
              key=lambda g: math.hypot(g.x_m - pose.x, g.y_m - pose.y))
    rig = rig_of(fr)
    lx, ly = pose.to_local(np.array([[car.x_m, car.y_m]]))[0]
    c, s = math.cos(car.yaw_rad - pose.yaw), math.sin(car.yaw_rad - pose.yaw)
    corners = np.array([[lx + c * a - s * b, ly + s * a + c * b, z] for a in (-0.23, 0.23)
                         for b in (-0.145, 0.145) for z in (0.0, 0.12)])
    behind = [cam.name for cam in rig.cameras
              if ((corners @ np.linalg.inv(cam.T_base_cam)[:3, :3].T + np.linalg.inv(cam.T_base_cam)[:3, 3])[:, 2] < 0).any()]
    assert "front" in behind  # the case under test
    ds = ObstacleDetector(rig).detect({n: f.rgb for n, f in fr.items()}, pose)
    err = min(math.hypot(d.x_m - car.x_m, d.y_m - car.y_m) for d in ds if d.class_id == PARKED_CAR)
    assert err < 0.02, err


def test_hull_edge_lines_give_the_signed_distance_inside_the_convex_hull():
    """The vectorised silhouette (projected solid edges, hull test per edge) equals OpenCV's
    convex hull: inside it, the min over the lines is the distance to the hull boundary."""
    import cv2

    from icoil.perception.solids import hull_edge_lines, prism_edges, solid_vertices
    rng = np.random.default_rng(0)
    for round_, n in ((False, 4), (True, 12)):
        base = solid_vertices(0.46, 0.29, 0.12, round_, n)
        edges = prism_edges(len(base) // 2)
        for _ in range(20):
            # a random perspective-ish projection of the solid: vertices in px
            R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            p = base @ R.T * 60 + (80, 60, 0)
            uv = p[:, :2] / (1 + 0.002 * p[:, 2:3])
            coef = hull_edge_lines(uv[None], edges)[0]
            hull = cv2.convexHull(uv.astype(np.float32))
            pts = rng.uniform(uv.min(axis=0), uv.max(axis=0), (200, 2))
            ours = (pts @ coef[:, :2].T + coef[:, 2]).min(axis=1)
            ref = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), True) for x, y in pts])
            inside = ref > 1e-3
            assert np.allclose(ours[inside], ref[inside], atol=1e-3)
            assert (ours[ref < -1e-3] < 0).all()  # outside: negative


def test_hints_seed_and_hold_tracks_and_keep_them_on_target(sim):
    """With the tracker's predictions as hints (as the node runs it), settled parked cars are
    held on most frames (no refinement) and re-measured on the others, and the tracks stay
    on the ground truth (oriented IoU)."""
    from icoil.perception.detector import PARKED_CAR
    tracker, det, held, ious = Tracker(), None, 0, []
    for fr, pose, gt, counts in drive_frames(sim, "easy", 2, 30):
        det = det or ObstacleDetector(rig_of(fr))
        now = sim.sim_time_ns
        hints = tracker.predict(now)
        ds = det.detect({n: f.rgb for n, f in fr.items()}, pose, hints)
        held += sum(d.held for d in ds)
        tracks = tracker.update(now, ds)
        for g in gt:
            if g.kind == PARKED_CAR and counts.get(g.object_id, 0) >= 20 and _near(pose, g):
                box = (g.x_m, g.y_m, g.yaw_rad, g.length_m, g.width_m)
                ious.append(max((oriented_iou(box, (t.x_m, t.y_m, t.yaw_rad, t.length_m, t.width_m))
                                 for t in tracks if t.class_id == PARKED_CAR), default=0.0))
    assert held >= 10, held
    assert len(ious) >= 20 and np.mean(np.array(ious) >= 0.5) >= 0.9, ious


def _det(x, y, cls="parked_car", ego=(0.0, 0.0, 0.0), held=False):
    from icoil.perception.calibration import Pose2D
    from icoil.perception.detector import Detection
    bx, by = Pose2D(*ego).to_local(np.array([[x, y]]))[0]
    return Detection(class_id=cls, score=0.9, x_m=x, y_m=y, yaw_rad=0.3 + ego[2], base_x_m=bx, base_y_m=by,
                     base_yaw_rad=0.3, length_m=0.46, width_m=0.29, held=held)


def test_static_fusion_weights_depth_less_than_bearing_and_ignores_held_detections():
    """Two views of a parked car at (1, 0), each 10 cm off along its own line of sight (depth
    is what a pixel row gets wrong): the fused position is near the truth, not the plain mean.
    A held detection (the track's own pose re-used) changes nothing."""
    tr = Tracker()
    tr.update(0, [_det(1.1, 0.0, ego=(0.0, 0.0, 0.0))])  # seen from the west: depth error along x
    out = tr.update(50_000_000, [_det(1.0, 0.1, ego=(1.0, -1.2, math.pi / 2))])  # from the south: along y
    assert len(out) == 1
    t = out[0]
    assert math.hypot(t.x_m - 1.0, t.y_m - 0.0) < 0.03, t  # the plain mean would be 7 cm off
    out = tr.update(100_000_000, [_det(1.1, 0.1, held=True)])
    assert (out[0].x_m, out[0].y_m) == (t.x_m, t.y_m) and out[0].hits == t.hits + 1


@pytest.mark.parametrize("step_m,expect_max_m", [(0.05, 0.01), (0.0, None)])
def test_a_standing_cars_repeated_biased_view_does_not_walk_a_static_track(step_m, expect_max_m):
    """Driving up to a parked car at (1, 0.5) (2 cm per frame, true measurements), then 600
    frames (30 s) standing 0.6 m from it, every view 9 cm off (one pose, one error: as on hard
    seed 520). Views count by the ego's travel (TrackerConfig.view_step_m); with that off
    (step 0, the old per-frame fusion and forgetting) the track walks to the biased view."""
    from icoil.perception.tracker import TrackerConfig
    tr = Tracker(TrackerConfig(view_step_m=step_m))
    k = 0
    for k in range(30):  # up to the standing pose
        out = tr.update(k * 50_000_000, [_det(1.0, 0.5, ego=(0.5 - 0.02 * (29 - k), 0.1, 0.5))])
    assert math.hypot(out[0].x_m - 1.0, out[0].y_m - 0.5) < 1e-6
    for j in range(600):
        out = tr.update((k + 1 + j) * 50_000_000, [_det(1.0, 0.41, ego=(0.5, 0.1, 0.5))])
    off = math.hypot(out[0].x_m - 1.0, out[0].y_m - 0.5)
    if expect_max_m is None:
        assert off > 0.08  # the old rule converges on the biased view
    else:
        assert off < expect_max_m, off
        for m in range(10):  # the car moves on and sees it right again: the track comes back
            out = tr.update((k + 601 + m) * 50_000_000, [_det(1.0, 0.5, ego=(0.5 - 0.05 * (m + 1), 0.1, 0.5))])
        assert math.hypot(out[0].x_m - 1.0, out[0].y_m - 0.5) < 0.02


def _car(x, y, yaw, ego):
    from icoil.perception.calibration import Pose2D
    from icoil.perception.detector import Detection
    bx, by = Pose2D(*ego).to_local(np.array([[x, y]]))[0]
    return Detection(class_id="parked_car", score=0.9, x_m=x, y_m=y, yaw_rad=yaw, base_x_m=bx, base_y_m=by,
                     base_yaw_rad=yaw - ego[2], length_m=0.46, width_m=0.29)


@pytest.mark.parametrize("established", [True, False])
def test_bad_close_views_of_an_established_parked_car_neither_move_nor_replace_it(established):
    """As on bench easy seed 1007 and hard 1000: a parked car at (1, 0.5) seen right from 30
    poses, then, close to it, a box fitted over it and its neighbour (90 deg off, 24 cm away),
    no detection for 10 frames, and a partial view 7 cm and 34 deg off. The established track
    stays where the 30 views put it, and no second box appears; with the rule off
    (``static_confirm_hits`` out of reach) the track is dragged off or lost and replaced by the
    bad view."""
    from icoil.perception.tracker import TrackerConfig
    cfg = TrackerConfig() if established else TrackerConfig(static_confirm_hits=10**9)
    tr, k, dt = Tracker(cfg), 0, 50_000_000
    yaw = math.pi / 2
    for k in range(30):
        out = tr.update(k * dt, [_car(1.0, 0.5, yaw, ego=(0.4 + 0.02 * k, 1.2, -0.6))])
    bad = [[_car(0.78, 0.6, 0.0, ego=(1.0, 1.0, -0.7))]] * 6 + [[]] * 10 + [[_car(1.07, 0.52, yaw - 0.6,
                                                                               ego=(1.0, 1.0, -0.7))]] * 2
    worst = 0.0
    for j, dets in enumerate(bad):
        out = tr.update((k + 1 + j) * dt, dets)
        near = [t for t in out if math.hypot(t.x_m - 1.0, t.y_m - 0.5) < 0.35]
        worst = max([worst] + [math.hypot(t.x_m - 1.0, t.y_m - 0.5) + abs(math.remainder(t.yaw_rad - yaw, math.pi))
                               for t in near] + ([1.0] if len(near) != 1 else []))
    if not established:
        assert worst > 0.05  # the old rule: dragged off, lost, or a second box
        return
    assert worst < 1e-6, worst
    assert len(out) == 1  # no second box over the neighbour


def test_an_unseen_parked_car_coasts_long_but_a_stale_copy_beside_a_seen_one_does_not():
    """An established parked-car track that goes unseen keeps being reported (a car in the
    blind zone beside ours); one that another track, detected now, overlaps is a stale copy of
    that object (hard seed 1009: 8 cm off, it coasted on and was dragged onto a phantom in the
    goal slot) and is dropped after the usual 5 frames."""
    dt = 50_000_000
    for rival in (False, True):
        tr = Tracker()
        for k in range(30):
            tr.update(k * dt, [_car(1.0, 0.5, 0.0, ego=(1.0, 1.5 + 0.02 * k, -math.pi / 2))])
        for m in range(50):
            dets = [_car(1.3, 0.5, 0.0, ego=(1.3, 1.8, -math.pi / 2))] if rival else []  # seen from 1.1 m
            out = tr.update((30 + m) * dt, dets)
        old = [t for t in out if t.track_id == 1]
        if rival:
            assert old == [] and len(out) == 1      # the copy went; the car seen now stays
        else:
            assert len(old) == 1 and old[0].misses == 50 and (old[0].x_m, old[0].y_m) == pytest.approx((1.0, 0.5))


def test_a_few_misfit_views_of_an_occluded_parked_car_do_not_evict_its_track():
    """An established parked-car track unseen for a while (a pedestrian standing in front of
    the car hides it) and two views, from 1.1 m, of a box 80 deg off and 0.3 m beside it that
    overlaps it (hard seed 1014: the detector's misfit of the car's partly hidden end). The new
    track is as likely the misfit: the established one stays, the misfit, seen no more, goes."""
    dt = 50_000_000
    tr = Tracker()
    for k in range(30):
        tr.update(k * dt, [_car(1.0, 0.5, math.pi / 2, ego=(1.0, 1.5 + 0.02 * k, -math.pi / 2))])
    for m in range(60):
        dets = [_car(1.0, 0.2, math.pi / 2 + 1.4, ego=(1.0, 1.3, -math.pi / 2))] if m in (4, 5) else []
        out = tr.update((30 + m) * dt, dets)
    assert [t.track_id for t in out] == [1]
    assert (out[0].x_m, out[0].y_m) == pytest.approx((1.0, 0.5))
    assert abs(math.remainder(out[0].yaw_rad - math.pi / 2, math.pi)) < 0.01


def test_near_views_still_correct_a_parked_car_track_built_from_far_views():
    """The detector gets far parked cars' heading wrong (80-90 deg at 2 m): 20 views from 2 m
    give the track the wrong heading, but they weigh little against a view from 0.5 m
    (TrackerConfig.static_evidence_ratio): the near views are fused and the heading comes right."""
    tr, dt = Tracker(), 50_000_000
    for k in range(20):
        out = tr.update(k * dt, [_car(1.0, 0.5, 0.0, ego=(-1.0 - 0.05 * k, 0.5, 0.0))])
    assert out[0].hits == 20 and abs(math.remainder(out[0].yaw_rad, math.pi)) < 0.01
    for m in range(10):
        out = tr.update((20 + m) * dt, [_car(1.0, 0.5, math.pi / 2, ego=(0.3 - 0.05 * m, 0.5, 0.0))])
    assert len(out) == 1 and abs(math.remainder(out[0].yaw_rad - math.pi / 2, math.pi)) < 0.01


def test_a_one_frame_blob_does_not_coast_but_a_confirmed_track_does():
    """Hard-level noise: a detection seen once is reported that frame only; a track with
    ``coast_min_hits`` detections keeps being reported (coasting) when missed."""
    tr = Tracker()
    dt = 50_000_000
    assert len(tr.update(0, [_det(1.0, 0.5, cls="pedestrian")])) == 1  # a new object: reported at once
    assert tr.update(dt, []) == []  # one hit, then missed: not reported
    for k in range(2, 5):
        tr.update(k * dt, [_det(0.0, 0.5, cls="pedestrian")])
    out = tr.update(5 * dt, [])
    assert len(out) == 1 and out[0].misses == 1 and out[0].hits == 3


def test_an_unseen_pedestrian_stays_where_last_seen_and_grows_instead_of_walking_on():
    """Bench seed 1014 (normal and hard, both methods): a pedestrian close in front of the car
    left the cameras' view as it turned back at the end of its walk; the coasting track went on
    at the old velocity, 6 cm the wrong way in 6 frames, and the car hit it. A coasting moving
    track is now reported where it was last seen, grown by twice its speed x the time unseen,
    velocity 0: wherever it walked, or stopped, it is inside."""
    tr, dt = Tracker(), 50_000_000
    for k in range(20):
        out = tr.update(k * dt, [_det(0.5, 1.0 - 0.0075 * k, cls="pedestrian")])   # 0.15 m/s down
    last = out[0]
    assert last.vy_mps == pytest.approx(-0.15, abs=0.02)
    for m in range(1, 5):                                     # unseen for 4 frames (0.2 s)
        out = tr.update((19 + m) * dt, [])
    t = out[0]
    assert (t.x_m, t.y_m) == pytest.approx((last.x_m, last.y_m)) and t.vx_mps == t.vy_mps == 0.0
    grow = t.length_m - last.length_m
    assert grow == pytest.approx(2 * 0.15 * 0.2, abs=0.01)
    for truth_y in (last.y_m - 0.15 * 0.2, last.y_m + 0.15 * 0.2, last.y_m):   # walked on, turned, stopped
        assert abs(truth_y - t.y_m) <= t.width_m / 2
    from icoil.perception.tracker import TrackerConfig
    old = Tracker(TrackerConfig(coast_in_place=False))
    for k in range(20):
        old.update(k * dt, [_det(0.5, 1.0 - 0.0075 * k, cls="pedestrian")])
    for m in range(1, 5):
        o = old.update((19 + m) * dt, [])[0]
    assert o.y_m < last.y_m - 0.025 and o.length_m == last.length_m   # the old rule walked it on


def test_predict_moves_tracks_without_changing_them():
    tr = Tracker()
    dt = 50_000_000
    for k in range(30):
        tr.update(k * dt, [_det(0.01 * k, 0.5, cls="pedestrian")])
    before = tr.tracks()
    pred = tr.predict(30 * dt + 10 * dt)  # 0.55 s after the last update
    assert pred[0].x_m == pytest.approx(before[0].x_m + before[0].vx_mps * 0.55)
    assert pred[0].stamp_ns == 40 * dt
    assert tr.tracks() == before


def test_colour_rules_out_of_range_are_a_config_error():
    from icoil.perception.colours import ColourRules
    from icoil.perception.errors import ConfigError
    with pytest.raises(ConfigError):
        ColourRules(red_max_g_pct=140)


def test_white_balance_undoes_the_hard_levels_colour_shift_on_twin_frames(sim):
    """The hard level shifts each image's colours (+-25 brightness, +-12 per channel); the floor
    gives the shift back, and the classes survive it (measured over 6 seeds x 20 frames:
    pedestrian pixels classed yellow 63 % -> 87 %, curb pixels classed yellow 6.2 % -> 0.1 %)."""
    from icoil.perception.colours import ColourRules, classify, floor_stats
    from twin.sim import FLOOR_ID, WALL_ID_BASE
    on, off = ColourRules(), ColourRules(floor_rgb=None)
    hits = {("on", "ped"): [0, 0], ("off", "ped"): [0, 0], ("on", "wall"): [0, 0], ("off", "wall"): [0, 0]}
    shifts = []
    for fr, pose, gt, counts in drive_frames(sim, "hard", 12, 40, every=4):
        peds = [g.object_id for g in gt if g.kind == PEDESTRIAN]
        for f in fr.values():
            floor = f.rgb[f.segmentation == FLOOR_ID]
            true = np.median(floor, axis=0) - np.asarray(on.floor_rgb)
            est = floor_stats(f.rgb, on)[0]
            assert np.all(np.abs(est - true) <= 2), (est, true)
            shifts.append(np.abs(true).max())
            for name, rules in (("on", on), ("off", off)):
                _, yellow = classify(f.rgb, rules, floor_stats(f.rgb, rules)[0])
                for what, m in (("ped", np.isin(f.segmentation, peds)),
                                ("wall", (f.segmentation >= WALL_ID_BASE) & (f.segmentation < WALL_ID_BASE + 4))):
                    hits[name, what][0] += int(yellow[m].sum())
                    hits[name, what][1] += int(m.sum())
    assert max(shifts) >= 10  # the frames were shifted (else this test shows nothing)
    rate = {k: a / max(n, 1) for k, (a, n) in hits.items()}
    assert hits["on", "ped"][1] >= 500, hits
    assert rate["on", "ped"] >= 0.8 and rate["on", "ped"] > rate["off", "ped"] + 0.05, rate
    assert rate["on", "wall"] <= 0.01 < rate["off", "wall"], rate  # seed 12: 83 % / 76 % and 0.1 % / 9 %


def test_white_balance_is_a_no_op_on_clean_frames_and_off_without_floor(sim):
    from icoil.perception.colours import ColourRules, floor_stats
    for fr, *_ in drive_frames(sim, "normal", 3, 1):
        for f in fr.values():
            assert np.all(floor_stats(f.rgb, ColourRules())[0] == 0)
    black = np.zeros((120, 160, 3), np.uint8)  # low chroma and dark: "floor" at 0, clipped to the bound
    assert np.all(floor_stats(black, ColourRules())[0] == -48)
    white = np.full((120, 160, 3), 250, np.uint8)  # no floor-like pixel at all: no correction
    assert np.all(floor_stats(white, ColourRules())[0] == 0)
    assert np.all(floor_stats(black, ColourRules(floor_rgb=None))[0] == 0)


@pytest.mark.parametrize("lx,ly", [(0.48, 0.0), (0.52, 0.07), (0.56, -0.09)])
def test_a_pedestrian_whose_feet_the_bumper_hides_is_still_found(sim, lx, ly):
    """A pedestrian 1-9 cm in front of the bumper: the bonnet hides its feet from the front
    camera (the ground is unseen up to ~12 cm ahead), so it had no contact edge and was not
    detected at all while it filled a third of the image; the car drove into it (normal seed
    1108: it had stopped for it, then re-planned and went forward). The edge where the body
    hides it, cast onto the ground, now stands in for its contact edge."""
    from icoil.perception.detector import DetectorConfig

    images, pose, ped, rig = _placed_pedestrian_frame(sim, lx, ly, noisy=False)
    plx, ply = pose.to_local(np.array([[ped.x_m, ped.y_m]]))[0]
    assert abs(plx - lx) < 0.01 and abs(ply - ly) < 0.01  # the placement under test

    def err(cfg):
        ds = ObstacleDetector(rig, cfg).detect(images, pose)
        return min((math.hypot(d.x_m - ped.x_m, d.y_m - ped.y_m) for d in ds if d.class_id == PEDESTRIAN),
                   default=math.inf)

    assert err(DetectorConfig(hidden_contact_classes=())) > 0.3  # visible contact edges only: missed
    assert err(DetectorConfig()) < 0.03


def _placed_pedestrian_frame(sim, lx: float, ly: float, noisy: bool):
    """The twin with the ego placed so that a pedestrian of normal seed 3 stands at (lx, ly)
    in base_link: (images, pose, the pedestrian's truth, rig)."""
    import dataclasses

    from twin.scenarios import make_scenario

    sc = make_scenario("normal", 3)
    sim.reset(sc)
    ped = next(g for g in sim.objects(include_walls=False) if g.kind == PEDESTRIAN)
    yaw = 0.4
    x = ped.x_m - (lx * math.cos(yaw) - ly * math.sin(yaw))
    y = ped.y_m - (lx * math.sin(yaw) + ly * math.cos(yaw))
    sim.reset(dataclasses.replace(sc, start_pose=(x, y, yaw), image_noise=noisy))
    ped = next(g for g in sim.objects(include_walls=False) if g.object_id == ped.object_id)
    fr = sim.render()
    return {n: f.rgb for n, f in fr.items()}, pose_of(sim), ped, rig_of(fr)


@pytest.mark.parametrize("lx,ly", [(1.7, 0.0), (1.7, -0.4), (1.7, 0.4), (2.1, 0.0)])
def test_a_far_pedestrian_in_a_clean_image_is_found_from_three_contact_points(sim, lx, ly):
    """1.3-1.7 m ahead of the bumper a pedestrian's bottom edge is 3 pixels wide: with the
    4-point cluster minimum it was not detected at all (measured 76 cm to the nearest box or
    none); in a clean image a 3-point cluster is such an edge, not noise (DetectorConfig
    .min_points_clean). Measured: within 3.3-5.3 cm."""
    from icoil.perception.detector import DetectorConfig

    images, pose, ped, rig = _placed_pedestrian_frame(sim, lx, ly, noisy=False)

    def err(cfg):
        ds = ObstacleDetector(rig, cfg).detect(images, pose)
        return min((math.hypot(d.x_m - ped.x_m, d.y_m - ped.y_m) for d in ds if d.class_id == PEDESTRIAN),
                   default=math.inf)

    assert err(DetectorConfig(min_points_clean=4)) > 0.3
    assert err(DetectorConfig()) < 0.06


def test_three_point_clusters_of_a_noisy_image_are_still_dropped(sim):
    """On noisy images (the hard level's pixel noise) the cluster minimum stays 4 points:
    there 3-point clusters are mostly noise (measured: hard precision 0.83 -> 0.79 with 3
    everywhere). The same placements with noise give the same detections either way."""
    from icoil.perception.detector import DetectorConfig

    for lx, ly in ((1.7, 0.0), (2.1, 0.0)):
        images, pose, _, rig = _placed_pedestrian_frame(sim, lx, ly, noisy=True)
        a = ObstacleDetector(rig, DetectorConfig()).detect(images, pose)
        b = ObstacleDetector(rig, DetectorConfig(min_points_clean=4)).detect(images, pose)
        assert [(d.class_id, round(d.x_m, 4), round(d.y_m, 4)) for d in a] == \
            [(d.class_id, round(d.x_m, 4), round(d.y_m, 4)) for d in b]


def _bench_frame(sim, level: str, seed: int, frames: int):
    """The twin after ``frames`` steps of benchmarks/bench_perception.py's drive (forward,
    steering sweep): its images, the rig, the ego pose and the ground truth."""
    from twin.scenarios import make_scenario

    sim.reset(make_scenario(level, seed))
    for k in range(frames):
        sim.set_command(DriveCommand(throttle=0.35, steer=0.6 * math.sin(0.07 * k + seed)))
        assert sim.step().outcome is None
    fr = sim.render()
    return {n: f.rgb for n, f in fr.items()}, rig_of(fr), pose_of(sim), sim.objects(include_walls=False)


def test_of_the_pieces_of_a_split_parked_car_the_best_matched_is_kept(sim):
    """Normal seed 1 after 30 frames of the perception bench's drive: the car 1.8 m away at
    the front and right cameras' seam gives three contact clusters; the one with the most
    points refines to a pose 29 deg and 8 cm off, the two smaller ones to the right pose.
    The kept box is now the piece whose silhouette matched best (mean refinement cost), not
    the best supported (DetectorConfig.split_by_cost). Measured: 0 deg, 2.4 cm (before: 29 deg).
    That was with the descent capped at 4 moves per step size; run to convergence (the
    default since session 13) the largest piece also refines to 8 deg, so the rule is shown
    with the capped search, and the default is checked as well."""
    from icoil.perception.detector import DetectorConfig
    from icoil.perception.refine import RefineConfig

    images, rig, pose, truth = _bench_frame(sim, "normal", 1, 30)
    car = min((g for g in truth if g.kind == "parked_car"), key=lambda g: math.hypot(g.x_m - 0.75, g.y_m + 0.49))

    def yaw_err(cfg):
        ds = [d for d in ObstacleDetector(rig, cfg).detect(images, pose)
              if d.class_id == "parked_car" and math.hypot(d.x_m - car.x_m, d.y_m - car.y_m) < 0.25]
        d = min(ds, key=lambda d: math.hypot(d.x_m - car.x_m, d.y_m - car.y_m))
        return math.degrees(abs(math.remainder(d.yaw_rad - car.yaw_rad, math.pi)))

    capped = RefineConfig(max_moves=4, clean_round_levels=None)
    assert yaw_err(DetectorConfig(split_by_cost=False, refine=capped)) > 20
    assert yaw_err(DetectorConfig(refine=capped)) < 5
    assert yaw_err(DetectorConfig()) < 5


def test_a_far_parked_cars_heading_is_found_when_the_descent_runs_to_convergence(sim):
    """Normal seed 8, frame 4 of the bench's drive: a parked car 2 m from the footprint
    centre, whose start pose is well off in heading. The descent capped at 4 moves per step
    size (the old default) stopped 51 deg off while still improving; run until no probe is
    better (max_moves 16) it ends 2 deg off. Over the first 25 frames of the 22 normal
    tuning episodes, raw car headings > 20 deg off: 174 -> 122 of 1003 (docs/perception.md)."""
    from icoil.perception.detector import DetectorConfig
    from icoil.perception.refine import RefineConfig

    images, rig, pose, truth = _bench_frame(sim, "normal", 8, 4)

    def yaw_errs(cfg):
        ds = [d for d in ObstacleDetector(rig, cfg).detect(images, pose) if d.class_id == "parked_car"]
        out = []
        for g in truth:
            near = [d for d in ds if math.hypot(d.x_m - g.x_m, d.y_m - g.y_m) < 0.25]
            if g.kind == "parked_car" and near:
                d = min(near, key=lambda d: math.hypot(d.x_m - g.x_m, d.y_m - g.y_m))
                out.append(math.degrees(abs(math.remainder(d.yaw_rad - g.yaw_rad, math.pi))))
        return out

    capped, converged = yaw_errs(DetectorConfig(refine=RefineConfig(max_moves=4))), yaw_errs(DetectorConfig())
    assert len(converged) == len(capped)
    worst = int(np.argmax(capped))
    assert capped[worst] > 40 and converged[worst] < 5, (capped, converged)
    assert max(converged) < 10  # and no other car got worse than the cap left it (measured: 6.2 deg both)


def test_a_far_pedestrian_in_a_clean_image_is_placed_with_the_finer_steps(sim):
    """Normal seed 13, frame 17 of the bench's drive: a pedestrian 1.8 m away (clean images).
    Its 12 cm box needs the centre within 4 cm for IoU 0.5; the descent's last step of 1 cm
    left it 4.7 cm off, two more halvings (``RefineConfig.clean_round_levels`` 4: down to
    2.5 mm) place it 1.6 cm off. Over the first 25 frames of the normal tuning episodes,
    pedestrians within 2.2 m more than 4 cm off: 115 -> 99 of 841."""
    from icoil.perception.detector import DetectorConfig
    from icoil.perception.refine import RefineConfig

    images, rig, pose, truth = _bench_frame(sim, "normal", 13, 17)

    def reach(g):  # from the ego footprint's centre (base_link x = 0.18 m)
        x, y = pose.to_local(np.array([[g.x_m, g.y_m]]))[0]
        return math.hypot(x - 0.18, y)

    ped = min((g for g in truth if g.kind == PEDESTRIAN), key=lambda g: abs(reach(g) - 1.77))
    assert abs(reach(ped) - 1.77) < 0.02

    def err(cfg):
        ds = [d for d in ObstacleDetector(rig, cfg).detect(images, pose) if d.class_id == PEDESTRIAN]
        return min(math.hypot(d.x_m - ped.x_m, d.y_m - ped.y_m) for d in ds)

    assert err(DetectorConfig(refine=RefineConfig(clean_round_levels=None))) > 0.04
    assert err(DetectorConfig()) < 0.025
