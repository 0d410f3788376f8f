"""g on frames rendered by the twin: geometry of the BEV, stitching, IL input, bad input."""

from __future__ import annotations

import time

import numpy as np
import pytest

from icoil.perception.bev import BevConfig, BevTransformer, to_il_input
from icoil.perception.calibration import ground_points, project_points
from icoil.perception.errors import ImageError
from twin.config import TwinConfig
from twin.scenarios import make_scenario
from twin.sim import FLOOR_ID, GOAL_MARK_ID, LINE_ID, TwinSim

from .frames import rig_of


@pytest.fixture(scope="module")
def scene():
    with TwinSim(TwinConfig()) as sim:
        sim.reset(make_scenario("easy", 2))
        fr = sim.render()
        e = sim.ego_state()
        yield fr, (e.x_m, e.y_m, e.yaw_rad)


def test_pixel_and_ground_coordinates_are_inverse_and_axes_as_documented():
    cfg = BevConfig()
    assert cfg.extent_m == pytest.approx(4.0)
    centre = cfg.pixel_of(np.array([[cfg.centre_x_m, cfg.centre_y_m]]))[0]
    assert centre == pytest.approx([79.5, 79.5])
    ahead, left = cfg.pixel_of(np.array([[cfg.centre_x_m + 1.0, 0.0], [cfg.centre_x_m, 1.0]]))
    assert ahead == pytest.approx([79.5, 39.5])  # +x is up (smaller row)
    assert left == pytest.approx([39.5, 79.5])  # +y (left) is to the image's left
    pts = np.random.default_rng(0).uniform(-2, 2, (50, 2))
    assert cfg.ground_of(cfg.pixel_of(pts)) == pytest.approx(pts)


def test_a_known_ground_point_lands_on_its_bev_pixel(scene):
    """Every BEV pixel comes from the camera pixel its ground point projects to (ground truth:
    the twin's T_world_cam), and the segmentation class agrees at painted lot features."""
    fr, _ = scene
    rig = rig_of(fr)
    bev_t = BevTransformer(rig)
    cfg = bev_t.config
    # carry each camera's segmentation (as an image) through the remap: ground classes must survive
    seg_imgs = {}
    for n, f in fr.items():
        s = f.segmentation
        seg_imgs[n] = np.stack([(s == FLOOR_ID), (s == LINE_ID), (s == GOAL_MARK_ID)], axis=-1).astype(np.uint8) * 255
    bev_seg = bev_t.transform(seg_imgs)
    # known ground points: the goal slot centre and a line, from the world into base_link
    for n, f in fr.items():
        cam = next(c for c in rig.cameras if c.name == n)
        v, u = np.nonzero(f.segmentation == GOAL_MARK_ID)
        if len(u) < 30:
            continue
        xy, ok = ground_points(cam, u.astype(float), v.astype(float))
        cr = cfg.pixel_of(xy[ok])
        inside = (cr >= 0).all(axis=1) & (cr < cfg.size_px - 1).all(axis=1)
        r, c = np.rint(cr[inside, 1]).astype(int), np.rint(cr[inside, 0]).astype(int)
        src = bev_t.camera_of_pixel[r, c] == rig.names.index(n)
        if src.sum() < 10:
            continue
        # within 1 px: the BEV pixel or a neighbour shows the goal mark
        hit = np.zeros(int(src.sum()), bool)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr = np.clip(r[src] + dr, 0, cfg.size_px - 1)
                cc = np.clip(c[src] + dc, 0, cfg.size_px - 1)
                hit |= bev_seg[rr, cc, 2] > 127
        assert hit.mean() > 0.97, (n, hit.mean())
        break
    else:
        pytest.skip("goal mark not seen by any camera in this scene")


def test_world_ground_point_projects_through_published_calibration(scene):
    """base_link ground point -> BEV pixel -> camera pixel equals the twin's own projection."""
    fr, (x, y, yaw) = scene
    rig = rig_of(fr)
    cfg = BevConfig()
    c, s = np.cos(yaw), np.sin(yaw)
    for n, f in fr.items():
        cam = next(cc for cc in rig.cameras if cc.name == n)
        fwd = cam.T_base_cam[:2, 2] / np.linalg.norm(cam.T_base_cam[:2, 2])
        p_base = cam.origin_m[:2] + 0.8 * fwd
        col_row = cfg.pixel_of(p_base[None])[0]
        back = cfg.ground_of(col_row[None])[0]
        assert back == pytest.approx(p_base, abs=1e-9)
        uv, _ = project_points(cam, np.array([[*back, 0.0]]))
        pw = np.array([x + c * back[0] - s * back[1], y + s * back[0] + c * back[1], 0.0, 1.0])
        pc = np.linalg.inv(f.T_world_cam) @ pw
        uv_twin = (f.K @ (pc[:3] / pc[2]))[:2]
        assert np.hypot(*(uv[0] - uv_twin)) < 0.1  # well within 1 px: same ground point


def test_bev_is_stitched_from_all_cameras_and_fast(scene):
    fr, _ = scene
    bev_t = BevTransformer(rig_of(fr))
    imgs = {n: f.rgb for n, f in fr.items()}
    bev = bev_t.transform(imgs)
    assert bev.shape == (160, 160, 3) and bev.dtype == np.uint8
    used = set(np.unique(bev_t.camera_of_pixel)) - {-1}
    assert used == {0, 1, 2, 3}
    assert (bev_t.camera_of_pixel >= 0).mean() > 0.9
    # the floor dominates the ground around the car
    grey = (np.abs(bev.astype(int) - [71, 71, 78]).sum(axis=2) < 20).mean()
    assert grey > 0.3
    il = to_il_input(bev)
    assert il.shape == (64, 64, 3) and il.dtype == np.uint8
    t = time.perf_counter()
    for _ in range(20):
        bev_t.transform(imgs)
    assert (time.perf_counter() - t) / 20 < 0.05  # loose bound; benchmarks/ has the timing


def test_missing_and_bad_images(scene):
    fr, _ = scene
    bev_t = BevTransformer(rig_of(fr))
    imgs = {n: f.rgb for n, f in fr.items() if n != "rear"}
    bev = bev_t.transform(imgs)
    rear = bev_t.camera_of_pixel == bev_t.calibration.names.index("rear")
    assert (bev[rear] == 0).all()
    with pytest.raises(ImageError):
        bev_t.transform({"front": np.zeros((10, 10, 3), np.uint8)})


# sha256 of the camera images (sorted by name) and of g's BEV for two twin frames, recorded with
# the committed g that produced the IL model's training data (icoil/il/models/default.pt)
_GOLDEN = {("easy", 2): ("3a1c877f8dfd7af9", "57d05724e5d6e0b8d07f886859947319d51d8c6306c0ce0d2bbc7dbfab4d383b"),
           ("normal", 3): ("1e29c37f65f3fef4", "815e07e19a0b84bfe8bc7986293da222d852ea8391910942c331b7cadf0f5804")}


def test_bev_pixels_are_exactly_those_the_il_model_was_trained_on():
    """g must not change its output (the shipped IL model was trained on it): the BEV of two
    twin frames is bit-identical to the one the committed g produced."""
    import hashlib

    from twin.vehicle import DriveCommand
    with TwinSim(TwinConfig()) as sim:
        for (level, seed), (img_digest, bev_digest) in _GOLDEN.items():
            sim.reset(make_scenario(level, seed))
            for _ in range(6):
                sim.set_command(DriveCommand(throttle=0.3, steer=0.3))
                sim.step()
            fr = sim.render()
            got = hashlib.sha256(b"".join(fr[n].rgb.tobytes() for n in sorted(fr))).hexdigest()[:16]
            assert got == img_digest, "the twin's camera images changed: re-record the BEV digests with the g " \
                                      "the IL model was trained on (this test pins g, not the twin)"
            bev = BevTransformer(rig_of(fr)).transform({n: f.rgb for n, f in fr.items()})
            assert hashlib.sha256(bev.tobytes()).hexdigest() == bev_digest, (level, seed)
