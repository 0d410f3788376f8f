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
