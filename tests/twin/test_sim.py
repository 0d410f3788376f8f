"""TwinSim: determinism across processes, bicycle circle, collisions, commands, cameras."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pybullet as pb
import pytest

from twin.config import TwinConfig
from twin.errors import InvalidCommandError, SimStateError, TwinError
from twin.scenarios import make_scenario
from twin.sim import EGO_ID, TwinSim
from twin.vehicle import DriveCommand

SCRIPT = textwrap.dedent("""
    from twin.scenarios import make_scenario
    from twin.sim import TwinSim
    from twin.vehicle import DriveCommand
    with TwinSim() as sim:
        sim.reset(make_scenario("normal", 7))
        for i in range(80):
            sim.set_command(DriveCommand(throttle=0.4, steer=0.6 if i < 40 else -0.3, reverse=i >= 60))
            sim.step()
        print(sim.trajectory_hash())
""")


@pytest.fixture
def sim():
    with TwinSim() as s:
        yield s


def drive(sim, cmd, frames):
    status = None
    for _ in range(frames):
        sim.set_command(cmd)
        status = sim.step()
        if status.outcome:
            break
    return status


def test_same_seed_same_trajectory_hash_in_two_processes(sim):
    hashes = [subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout.strip()
              for _ in range(2)]
    assert len(hashes[0]) == 64 and hashes[0] == hashes[1]
    other = subprocess.run([sys.executable, "-c", SCRIPT.replace('"normal", 7', '"normal", 8')],
                           capture_output=True, text=True, check=True).stdout.strip()
    assert other != hashes[0]


def test_reset_twice_in_one_process_is_bitwise_identical(sim):
    out = []
    for _ in range(2):
        sim.reset(make_scenario("hard", 2))
        drive(sim, DriveCommand(throttle=0.5, steer=-0.4), 30)
        out.append((sim.trajectory_hash(), sim.render(("front",))["front"].rgb.tobytes(),
                    [d.x_m for d in sim.detections()]))
    assert out[0] == out[1]


@pytest.mark.parametrize("steer", [-1.0, 1.0])
def test_constant_command_drives_the_bicycle_circle(sim, steer):
    sim.reset(make_scenario("sensitivity", 0, n_obstacles=0))
    sim.place_ego(0.0, -0.095 if steer < 0 else 1.095, 0.0)
    pts, speeds = [], []
    for i in range(160):
        sim.set_command(DriveCommand(throttle=0.3, steer=steer))
        assert sim.step().outcome is None
        if i >= 20:
            s = sim.ego_state()
            pts.append((s.x_m, s.y_m))
            speeds.append(s.speed_mps)
    xy = np.array(pts)
    a = np.c_[2 * xy, np.ones(len(xy))]
    cx, cy, c = np.linalg.lstsq(a, (xy ** 2).sum(1), rcond=None)[0]
    radius = math.sqrt(c + cx ** 2 + cy ** 2)
    cfg = sim.config.vehicle
    predicted = cfg.wheelbase_m / math.tan(cfg.max_steer_rad)
    assert radius == pytest.approx(predicted, rel=0.03)
    assert (cy > xy[0, 1]) == (steer < 0)  # steer < 0 (CARLA) turns left, centre to the north
    assert np.mean(speeds) == pytest.approx(0.3, rel=0.03)


def test_collision_with_a_wall(sim):
    sim.reset(make_scenario("sensitivity", 0))
    sim.place_ego(-1.8, 0.5, math.pi)
    st = drive(sim, DriveCommand(throttle=0.5), 100)
    assert st.outcome == "collision"
    assert {c.kind for c in st.collisions} == {"wall"}
    assert sim.episode_record().to_dict()["collisions"][0]["kind"] == "wall"


def test_collision_with_a_parked_car(sim):
    sc = make_scenario("easy", 1)
    sim.reset(sc)
    car = next(o for o in sc.obstacles if o.slot == 4)
    sim.place_ego(car.x_m, 0.6, -math.pi / 2)
    st = drive(sim, DriveCommand(throttle=0.4), 100)
    assert st.outcome == "collision"
    assert [(c.object_id, c.kind) for c in st.collisions] == [(car.obstacle_id, "parked_car")]


def pedestrian_ahead(sim, sc):
    sim.reset(sc)
    ped = sc.obstacles[-1]
    x, y = sim.objects()[-5].x_m, sim.objects()[-5].y_m  # the pedestrian (walls come last)
    vy = sim.objects()[-5].vy_mps
    # Ego across the pedestrian's path, 0.25 m ahead of it, at rest.
    sim.place_ego(x - 0.18, y + math.copysign(0.25, vy), 0.0)
    return ped


def test_pedestrian_walking_into_the_car_is_a_collision():
    cfg = TwinConfig().override("scenario", pedestrian_yield_to_ego=False)
    with TwinSim(cfg) as sim:
        sc = make_scenario("sensitivity", 4, n_moving=1, config=cfg)
        ped = pedestrian_ahead(sim, sc)
        st = drive(sim, DriveCommand(brake=1.0), 60)
        assert st.outcome == "collision"
        assert [(c.object_id, c.kind) for c in st.collisions] == [(ped.obstacle_id, "pedestrian")]


def test_pedestrian_yields_to_a_stopped_car_then_turns_back(sim):
    sc = make_scenario("sensitivity", 4, n_moving=1)
    pedestrian_ahead(sim, sc)
    vy0 = sim.objects()[-5].vy_mps
    standing = False
    for _ in range(30):
        assert drive(sim, DriveCommand(brake=1.0), 1).outcome is None
        standing |= sim.objects()[-5].vy_mps == 0.0
    assert standing  # it stopped rather than walk into the car
    turned = False
    for _ in range(30):
        assert drive(sim, DriveCommand(brake=1.0), 1).outcome is None
        turned |= sim.objects()[-5].vy_mps * vy0 < 0
    assert turned  # then it turned round and walked away (config: pedestrian_turn_back_s)


def test_bad_commands_rejected_and_the_sim_goes_on(sim):
    sim.reset(make_scenario("easy", 0))
    drive(sim, DriveCommand(throttle=0.5), 20)
    v = sim.ego_state().speed_mps
    for bad in ({"throttle": math.nan}, {"steer": 3.0}, {"brake": -1.0}):
        with pytest.raises(InvalidCommandError):
            sim.set_command(DriveCommand(**bad))
        sim.count_invalid_command()
    with pytest.raises(TwinError):
        sim.set_command({"throttle": 1.0})
    for _ in range(5):
        sim.step()  # the last good command (throttle 0.5) stays in effect
    assert sim.ego_state().speed_mps >= v - 0.01
    assert sim.episode_record().invalid_commands == 4


def test_stale_command_brakes_to_a_stop(sim):
    sim.reset(make_scenario("easy", 0))
    drive(sim, DriveCommand(throttle=0.6), 30)
    for _ in range(40):  # no command for 2 s
        sim.step()
    assert abs(sim.ego_state().speed_mps) < 0.02
    assert sim.episode_record().stale_command_frames >= 25


def test_use_before_reset_and_after_close_raise():
    sim = TwinSim()
    with pytest.raises(SimStateError):
        sim.step()
    sim.close()
    sim.close()
    with pytest.raises(SimStateError):
        sim.reset(make_scenario("easy", 0))


def test_sim_time_and_ego_state(sim):
    sim.reset(make_scenario("easy", 5))
    assert sim.sim_time_ns == 0
    drive(sim, DriveCommand(throttle=1.0, reverse=True), 20)
    s = sim.ego_state()
    assert sim.sim_time_ns == s.stamp_ns == 1_000_000_000
    assert s.gear == -1 and s.speed_mps < -0.5
    kinds = {o.kind for o in sim.objects()}
    assert kinds == {"parked_car", "wall"}


def test_render_gives_rgb_masks_and_calibration(sim):
    sim.reset(make_scenario("normal", 3))
    frames = sim.render()
    assert set(frames) == {"front", "rear", "left", "right"}
    cam = sim.config.cameras
    for f in frames.values():
        assert f.rgb.shape == (cam.height_px, cam.width_px, 3) and f.rgb.dtype == np.uint8
        assert f.segmentation.shape == f.rgb.shape[:2] and f.segmentation.dtype == np.int32
        assert f.K.shape == (3, 3) and f.T_base_cam.shape == (4, 4)
        np.testing.assert_allclose(f.T_base_cam[:3, :3] @ f.T_base_cam[:3, :3].T, np.eye(3), atol=1e-12)
    seen = set(np.unique(np.concatenate([f.segmentation.ravel() for f in frames.values()])))
    kinds = sim.object_kinds()
    assert seen <= set(kinds) | {-1}
    assert {"floor", "wall", "parked_car"} <= {kinds[i] for i in seen if i >= 0}


def egl_available():
    import importlib.util
    return importlib.util.find_spec("eglRenderer") is not None


@pytest.mark.parametrize("renderer", ["tiny", pytest.param("egl", marks=pytest.mark.skipif(
    not egl_available(), reason="no EGL plugin in this pybullet build"))])
def test_ground_marker_projects_where_the_image_shows_it(renderer):
    """Put small magenta squares on the ground in view of each camera; their projection with
    K and T_world_cam must hit the rendered blob's centroid within 0.75 pixel."""
    cfg = TwinConfig().override("cameras", renderer=renderer)
    with TwinSim(cfg) as sim:
        check_marker_projection(sim)


def check_marker_projection(sim):
    sim.reset(make_scenario("sensitivity", 0))
    cid = sim.physics_client
    for name, f in sim.render().items():
        T = f.T_world_cam
        ray = T[:3, :3] @ np.array([0.25, 0.15, 1.0])  # a ray off the optical axis
        p = T[:3, 3] + ray * (-T[2, 3] / ray[2])  # its ground hit
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=(0.02, 0.02, 0.0005), rgbaColor=(1, 0, 1, 1),
                                   physicsClientId=cid)
        body = pb.createMultiBody(0, -1, vis, basePosition=(p[0], p[1], 0.0035), physicsClientId=cid)
        img = sim.render((name,))[name]
        pb.removeBody(body, physicsClientId=cid)
        rgb = img.rgb.astype(int)
        blob = (rgb[..., 0] > 120) & (rgb[..., 2] > 120) & (rgb[..., 1] < 60)
        assert blob.sum() >= 4, name
        vs, us = np.nonzero(blob)
        pc = np.linalg.inv(T) @ np.array([p[0], p[1], 0.0035, 1.0])
        u, v, w = img.K @ pc[:3]
        assert math.hypot(u / w - us.mean(), v / w - vs.mean()) < 0.75, name
        assert sim.render((name,))[name].segmentation[int(round(v / w)), int(round(u / w))] != EGO_ID
