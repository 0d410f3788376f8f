"""Geometry validation, footprint coverage and the low-level command map."""

import math

import numpy as np
import pytest

from icoil.co.errors import COError, InvalidBoxError, InvalidPoseError
from icoil.co.geometry import Box, Footprint, LotBounds, Pose2D, box_distance, boxes_to_rows
from icoil.co.lowlevel import LowLevelConfig, to_command
from icoil.co.plant import BicyclePlant


@pytest.mark.parametrize("field,value", [("x", math.nan), ("y", math.inf), ("yaw", -math.inf),
                                         ("length_m", -0.1), ("width_m", 0.0), ("vx", math.nan),
                                         ("length_m", math.nan), ("x", "abc")])
def test_malformed_box_is_rejected_with_clear_error(field, value):
    kw = dict(x=0.0, y=0.0, yaw=0.0, length_m=0.4, width_m=0.2)
    kw[field] = value
    with pytest.raises(InvalidBoxError) as info:
        Box(**kw)
    assert isinstance(info.value, COError) and isinstance(info.value, ValueError)
    assert "box" in str(info.value)


def test_nan_pose_rejected():
    with pytest.raises(InvalidPoseError):
        Pose2D(x=0.0, y=math.nan, yaw=0.0)


def test_covering_circles_cover_the_rectangle():
    fp = Footprint()
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-fp.REAR_OVERHANG_M, fp.LENGTH_M - fp.REAR_OVERHANG_M, 2000),
                           rng.uniform(-fp.WIDTH_M / 2, fp.WIDTH_M / 2, 2000)])
    centres = np.column_stack([fp.circle_offsets_m, np.zeros(fp.n_circles)])
    d = np.linalg.norm(pts[:, None, :] - centres[None], axis=-1).min(axis=1)
    assert np.all(d <= fp.circle_radius_m + 1e-12)
    # and the corners are exactly on the end circles
    assert np.isclose(np.linalg.norm(fp.corners_m[0] - centres[0]), fp.circle_radius_m)


def test_box_distance_exact_values():
    rows = boxes_to_rows([Box(x=1.0, y=0.0, yaw=math.pi / 2, length_m=0.4, width_m=0.2)])
    # box spans x in [0.9, 1.1], y in [-0.2, 0.2]
    d = box_distance(np.array([0.0, 1.0, 1.4, 1.0]), np.array([0.0, 0.5, 0.6, 0.0]), rows)[:, 0]
    assert np.allclose(d, [0.9, 0.3, math.hypot(0.3, 0.4), 0.0])


def test_lot_bounds_validation():
    with pytest.raises(COError):
        LotBounds(x_min=1.0, x_max=0.0)


def test_steer_sign_is_carla():
    cmd = to_command(0.2, 0.25, 0.2)
    assert cmd.steer == pytest.approx(-0.5) and not cmd.reverse
    assert to_command(0.2, -0.5, 0.2).steer == pytest.approx(1.0)


def test_throttle_inverts_powertrain_and_reverse_gear():
    cmd = to_command(-0.2, 0.0, -0.2)
    assert cmd.throttle == pytest.approx(0.2) and cmd.reverse and cmd.brake == 0.0
    plant = BicyclePlant(0.0, 0.0, 0.0)
    for _ in range(40):
        plant.step(to_command(0.3, 0.1, plant.v))
    assert plant.v == pytest.approx(0.3, abs=1e-9)
    assert plant.delta == pytest.approx(0.1, abs=1e-9)


def test_direction_change_brakes_and_stop_holds():
    c = to_command(-0.2, 0.0, 0.3)           # moving forward, wants reverse
    assert c.brake == 1.0 and c.throttle == 0.0
    c = to_command(0.0, 0.0, 0.15)
    assert c.throttle == 0.0 and c.brake == pytest.approx(1.0)
    c = to_command(0.0, 0.0, 0.0)
    assert c.brake >= LowLevelConfig().hold_brake and c.throttle == 0.0
    assert to_command(math.nan, 0.0, 0.0).brake == 1.0
    plant = BicyclePlant(0.0, 0.0, 0.0)
    plant.v, plant.gear = 0.3, 1
    for _ in range(10):
        plant.step(to_command(-0.2, 0.0, plant.v))
    assert plant.v < 0.0 and plant.gear == -1          # braked, switched gear, reversing
