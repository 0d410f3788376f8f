"""Scenario levels, the sensitivity family, seeds, the episode record and the config loader."""

import json

import pytest

from twin.config import TwinConfig
from twin.errors import ConfigError, ScenarioError
from twin.lot import slot_rect
from twin.obstacles import PedestrianSpec
from twin.record import RECORD_KEYS
from twin.scenarios import make_scenario
from twin.sim import TwinSim

CFG = TwinConfig()


@pytest.mark.parametrize("seed", range(8))
def test_levels_have_the_obstacles_the_paper_names(seed):
    easy, normal, hard = (make_scenario(lvl, seed) for lvl in ("easy", "normal", "hard"))
    assert (easy.n_static, easy.n_moving) == (3, 0)
    assert (normal.n_static, normal.n_moving) == (3, 2)
    assert (hard.n_static, hard.n_moving) == (3, 2)
    assert not (easy.image_noise or normal.box_noise) and hard.image_noise and hard.box_noise
    slots = [o.slot for o in easy.obstacles]
    assert slots[:2] == [4, 6] and slots[2] not in (4, 5, 6) and len(set(slots)) == 3
    goal = slot_rect(CFG.lot, 5)
    sc = CFG.scenario
    for p in (o for o in normal.obstacles if isinstance(o, PedestrianSpec)):
        x = p.path[0][0]
        assert not goal.x_min_m - p.radius_m <= x <= goal.x_max_m + p.radius_m
        assert sc.pedestrian_x_min_m <= x <= sc.pedestrian_x_max_m
        assert sc.pedestrian_speed_min_mps <= p.speed_mps <= sc.pedestrian_speed_max_mps
        assert [pt[1] for pt in p.path] == [sc.pedestrian_y_min_m, sc.pedestrian_y_max_m]
    lot = CFG.lot
    x, y, yaw = easy.start_pose
    assert lot.spawn_x_min_m <= x <= lot.spawn_x_max_m and lot.spawn_y_min_m <= y <= lot.spawn_y_max_m
    assert abs(yaw) <= lot.spawn_yaw_max_rad


def test_same_seed_same_scenario_other_seed_other():
    assert make_scenario("normal", 5) == make_scenario("normal", 5)
    assert make_scenario("normal", 5) != make_scenario("normal", 6)


@pytest.mark.parametrize("start, lo, hi", [("close", -0.9, -0.6), ("remote", -2.0, -1.7)])
def test_sensitivity_family(start, lo, hi):
    for n in range(10):
        s = make_scenario("sensitivity", 3, n_obstacles=n, n_moving=2, start=start)
        assert (s.n_static, s.n_moving) == (n, 2) and lo <= s.start_pose[0] <= hi
        assert len({o.obstacle_id for o in s.obstacles}) == n + 2
    # More obstacles keep the start pose and the earlier parked cars.
    a, b = make_scenario("sensitivity", 3, n_obstacles=2), make_scenario("sensitivity", 3, n_obstacles=6)
    assert a.start_pose == b.start_pose and a.obstacles == b.obstacles[:2]
    with pytest.raises(ScenarioError):
        make_scenario("sensitivity", 3, n_obstacles=10)


@pytest.mark.parametrize("kwargs", [{"level": "insane", "seed": 1}, {"level": "easy", "seed": -1},
                                    {"level": "easy", "seed": 1, "start": "far"},
                                    {"level": "easy", "seed": 1, "n_obstacles": 4},
                                    {"level": "sensitivity", "seed": 1, "n_moving": 9}])
def test_bad_scenario_requests(kwargs):
    with pytest.raises(ScenarioError):
        make_scenario(**kwargs)


def test_episode_record_keys_are_the_contract():
    with TwinSim() as sim:
        sim.reset(make_scenario("normal", 2, start="close"))
        sim.step()
        d = sim.episode_record().to_dict()
    assert tuple(d) == RECORD_KEYS
    assert {"seed", "level", "outcome", "parking_time_s", "final_pose_error"} <= set(d)
    assert set(d["final_pose_error"]) == {"position_m", "heading_deg"}
    assert (d["seed"], d["level"], d["start_kind"], d["n_obstacles"]) == (2, "normal", "close", 5)
    json.dumps(d)


def test_config_override_and_from_dict_reject_unknown_keys():
    cfg = TwinConfig.from_dict({"cameras": {"width_px": 320, "height_px": 240}, "judge": {"timeout_s": 30.0}})
    assert cfg.cameras.width_px == 320 and cfg.judge.timeout_s == 30.0 and cfg.lot == CFG.lot
    with pytest.raises(ConfigError):
        TwinConfig.from_dict({"judge": {"timeout": 30.0}})
    with pytest.raises(ConfigError):
        CFG.override("nope", x=1)
    with pytest.raises(ConfigError):
        CFG.override("physics", physics_hz=250)
