"""Drive command validation, the powertrain model, Ackermann geometry, the measured footprint."""

import math

import numpy as np
import pybullet as pb
import pytest

from twin.config import VehicleConfig
from twin.errors import InvalidCommandError, TwinError
from twin.vehicle import FORWARD, REVERSE, DriveCommand, EgoCar, Powertrain, ackermann

CFG = VehicleConfig()
DT = 0.05


@pytest.mark.parametrize("kwargs", [
    {"throttle": math.nan}, {"throttle": math.inf}, {"throttle": 1.01}, {"throttle": -0.1},
    {"steer": -1.5}, {"steer": math.nan}, {"brake": 2.0}, {"brake": -math.inf},
    {"throttle": "0.5"}, {"throttle": True}, {"reverse": 1}, {"hand_brake": "yes"},
])
def test_bad_commands_raise_the_twin_error(kwargs):
    with pytest.raises(InvalidCommandError) as info:
        DriveCommand(**kwargs)
    assert isinstance(info.value, TwinError) and isinstance(info.value, ValueError)


def test_good_command_edges_accepted():
    c = DriveCommand(throttle=1, steer=-1.0, brake=0.0, hand_brake=np.bool_(False), reverse=True)
    assert c.throttle == 1.0 and isinstance(c.throttle, float) and c.reverse is True


def run(pt, cmd, seconds):
    for _ in range(round(seconds / DT)):
        pt.step(cmd, DT)


def test_throttle_accelerates_at_the_limit_to_the_target_speed():
    pt = Powertrain(CFG)
    pt.step(DriveCommand(throttle=0.8), DT)
    assert pt.speed_mps == pytest.approx(CFG.accel_mps2 * DT)
    run(pt, DriveCommand(throttle=0.8), 2.0)
    assert pt.speed_mps == pytest.approx(0.8 * CFG.max_speed_mps)


def test_brake_overrides_throttle_and_coast_decelerates():
    pt = Powertrain(CFG)
    run(pt, DriveCommand(throttle=1.0), 2.0)
    pt.step(DriveCommand(throttle=1.0, brake=0.5), DT)
    assert pt.speed_mps == pytest.approx(1.0 - 0.5 * CFG.brake_decel_mps2 * DT)
    v = pt.speed_mps
    pt.step(DriveCommand(), DT)
    assert pt.speed_mps == pytest.approx(v - CFG.coast_decel_mps2 * DT)
    run(pt, DriveCommand(hand_brake=True, throttle=1.0), 1.0)
    assert pt.speed_mps == 0.0


def test_gear_changes_only_near_standstill():
    pt = Powertrain(CFG)
    run(pt, DriveCommand(throttle=0.5), 1.0)
    pt.step(DriveCommand(throttle=0.5, reverse=True), DT)
    assert pt.gear == FORWARD
    assert pt.speed_mps == pytest.approx(0.5 - CFG.brake_decel_mps2 * DT)
    run(pt, DriveCommand(throttle=0.5, reverse=True), 1.0)
    assert pt.gear == REVERSE and pt.speed_mps < 0.0
    run(pt, DriveCommand(throttle=0.5, reverse=True), 2.0)
    assert pt.speed_mps == pytest.approx(-0.5)


def test_steering_is_rate_limited_and_carla_signed():
    pt = Powertrain(CFG)
    pt.step(DriveCommand(steer=1.0), DT)  # CARLA: steer > 0 turns right -> negative delta
    assert pt.steer_rad == pytest.approx(-CFG.steer_rate_radps * DT)
    run(pt, DriveCommand(steer=1.0), 1.0)
    assert pt.steer_rad == pytest.approx(-CFG.max_steer_rad)


def test_ackermann_wheels_share_one_turn_centre():
    delta, v = 0.4, 0.5
    left, right, vl, vr = ackermann(delta, v, CFG)
    radius = CFG.wheelbase_m / math.tan(delta)
    h = CFG.track_m / 2
    assert math.tan(left) == pytest.approx(CFG.wheelbase_m / (radius - h))
    assert math.tan(right) == pytest.approx(CFG.wheelbase_m / (radius + h))
    assert (vl, vr) == pytest.approx((v * (radius - h) / radius, v * (radius + h) / radius))
    assert ackermann(0.0, v, CFG) == pytest.approx((0.0, 0.0, v, v))


def test_footprint_config_matches_the_urdf_links():
    cid = pb.connect(pb.DIRECT)
    try:
        car = EgoCar(cid, CFG, 0.0, 0.0, 0.0)
        boxes = [pb.getAABB(car.body, link, physicsClientId=cid) for link in range(pb.getNumJoints(car.body, physicsClientId=cid))]
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
    finally:
        pb.disconnect(cid)
    margin = 0.0025  # PyBullet pads AABBs by about 1 mm
    assert lo[0] == pytest.approx(CFG.footprint_x_min_m, abs=margin)
    assert hi[0] == pytest.approx(CFG.footprint_x_max_m, abs=margin)
    assert hi[1] == pytest.approx(CFG.footprint_half_width_m, abs=margin)
    assert lo[1] == pytest.approx(-CFG.footprint_half_width_m, abs=margin)
    assert hi[2] == pytest.approx(CFG.height_m, abs=margin)
