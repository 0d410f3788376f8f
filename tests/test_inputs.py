"""Boxes from the key space: velocities from track ids; blind-spot memory of pedestrians."""

from __future__ import annotations

import pytest

from keyspace import msgs
from icoil.inputs import BoxVelocityEstimator


def arr(t_s, objs):
    t = int(t_s * 1e9)
    return msgs.detection_array(t, "odom", [msgs.detection(t, "odom", x, y, 0.0, 0.12, 0.12, cls, 1.0, oid)
                                            for oid, cls, x, y in objs])


def test_velocity_from_track_ids():
    e = BoxVelocityEstimator(alpha=1.0)
    e.update(arr(0.0, [("p", "pedestrian", 0.0, 1.0)]))
    (b,) = e.update(arr(0.5, [("p", "pedestrian", 0.0, 1.1)]))
    assert (b.vx, b.vy) == pytest.approx((0.0, 0.2))


def test_pedestrian_vanishing_beside_the_car_is_held_then_released():
    e = BoxVelocityEstimator(blind_zone_m=0.6, blind_hold_s=3.0)
    ego = (0.0, 0.0)
    e.update(arr(0.0, [("p", "pedestrian", 0.3, 0.0), ("far", "pedestrian", 2.0, 0.0)]), ego)
    held = e.update(arr(0.05, []), ego)
    assert [(b.id, b.vx, b.vy) for b in held] == [("p", 0.0, 0.0)]  # the far one may just go
    assert [b.id for b in e.update(arr(2.0, []), ego)] == ["p"]
    assert e.update(arr(3.2, []), ego) == [] and e.update(arr(3.3, []), ego) == []  # released, stays so
    again = e.update(arr(3.4, [("q", "pedestrian", 0.32, 0.0)]), ego)
    assert [b.id for b in again] == ["q"]


def test_reappearing_under_a_new_id_ends_the_hold():
    e = BoxVelocityEstimator()
    ego = (0.0, 0.0)
    e.update(arr(0.0, [("p", "pedestrian", 0.3, 0.0)]), ego)
    e.update(arr(0.05, []), ego)
    assert [b.id for b in e.update(arr(0.10, [("p2", "pedestrian", 0.35, 0.0)]), ego)] == ["p2"]
    cars = BoxVelocityEstimator()
    assert [b.id for b in cars.update(arr(0.15, [("c", "parked_car", 0.3, 0.0)]), ego)] == ["c"]
    assert cars.update(arr(0.20, []), ego) == []  # only moving classes are held


def test_parking_task_aims_at_the_slot_centre_from_the_twins_message():
    """The twin's task (goal 8 cm off the back curb) becomes a goal with equal margins front and
    back; with centre_in_slot=False the task's goal is kept as sent."""
    import math

    from icoil.co.geometry import Footprint
    from icoil.inputs import parking_task
    from twin.config import TwinConfig
    from twin.node import TwinNode
    from twin.scenarios import make_scenario

    cfg = TwinConfig()
    sc = make_scenario("easy", 3)
    from types import SimpleNamespace

    # the twin node's own task builder, on just the state it reads
    holder = SimpleNamespace(sim=SimpleNamespace(scenario=sc, config=cfg), frame_id=lambda f: f)
    msg = TwinNode._task(holder, 0)
    fp = Footprint()
    kept = parking_task(msg, centre_in_slot=False)
    assert (kept.goal.x, kept.goal.y, kept.goal.yaw) == pytest.approx(sc.goal_pose)
    task = parking_task(msg)
    assert task.goal.x == pytest.approx(msg.slot_center.x) and task.goal.yaw == pytest.approx(math.pi / 2)
    rear_gap = task.goal.y - fp.REAR_OVERHANG_M - (msg.slot_center.y - msg.slot_depth_m / 2)
    front_gap = (msg.slot_center.y + msg.slot_depth_m / 2) - (task.goal.y - fp.REAR_OVERHANG_M + fp.LENGTH_M)
    assert rear_gap == pytest.approx(front_gap) and rear_gap > 0.12
    assert task.goal.y > kept.goal.y  # shallower than the twin's goal
