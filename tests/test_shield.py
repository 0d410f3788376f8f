"""The safety check on IL's commands: the rollout follows the powertrain; unsafe commands go to CO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icoil.co.controller import ParkingTask
from icoil.co.geometry import Box, LotBounds, Pose2D
from icoil.co.lowlevel import BRAKE, Command
from icoil.controller_node import Frame
from icoil.hsa import HSAConfig, Mode
from icoil.icoil_policy import ICOILPolicy
from icoil.shield import check_command, rollout
from keyspace import msgs
from .helpers import tiny_il_checkpoint

LOT = LotBounds()
EGO = (-1.0, 0.9, 0.0, 0.0, 0.0)


def test_rollout_follows_the_powertrain():
    s = rollout(EGO, Command(throttle=0.3))
    # 0.2 s at 1.5 m/s^2 up to 0.3 m/s (0.03 m), then 0.8 s at 0.3 m/s (0.24 m)
    assert s[-1, 0] - EGO[0] == pytest.approx(0.27, abs=0.01) and s[-1, 3] == pytest.approx(0.3)
    assert abs(s[-1, 1] - EGO[1]) < 1e-9
    left = rollout(EGO, Command(throttle=0.3, steer=-1.0))   # CARLA: steer < 0 turns left (CCW)
    assert left[-1, 2] > 0.3 and left[-1, 1] > EGO[1]
    rev = rollout((-1.0, 0.9, 0.0, 0.3, 0.0), Command(throttle=0.3, reverse=True))
    assert rev[1, 3] == pytest.approx(0.3 - 3.0 * 0.05) and rev[2, 3] == pytest.approx(0.0)  # brakes first
    assert rev[-1, 3] < 0
    stop = rollout((-1.0, 0.9, 0.0, 0.3, 0.0), BRAKE)
    assert stop[-1, 3] == 0.0 and stop[-1, 0] - EGO[0] == pytest.approx(0.015, abs=0.005)


def test_a_command_into_a_box_or_a_wall_is_unsafe_and_one_away_from_it_is_safe():
    ahead = [Box(x=-0.3, y=0.9, yaw=0.0, length_m=0.2, width_m=0.2)]   # 0.31 m gap to the bumper at 0
    fwd = check_command(EGO, Command(throttle=0.3), ahead, LOT)
    assert not fwd.safe and fwd.clearance_m < 0
    assert check_command(EGO, BRAKE, ahead, LOT).safe
    assert check_command(EGO, Command(throttle=0.3, reverse=True), ahead, LOT).safe
    assert check_command(EGO, Command(throttle=0.3, steer=-1.0), [], LOT).safe
    at_wall = (2.0, 0.9, 0.0, 0.0, 0.0)                                  # the east wall at x = 2.5
    assert not check_command(at_wall, Command(throttle=0.5), [], LOT).safe
    # already closer than the clearance (tight beside a neighbour): moving away is allowed
    beside = [Box(x=-0.85, y=1.065, yaw=0.0, length_m=0.4, width_m=0.02)]
    assert check_command(EGO, Command(throttle=0.2, steer=1.0), beside, LOT).safe       # turns right, away
    assert not check_command(EGO, Command(throttle=0.2, steer=-1.0), beside, LOT).safe  # turns into it
    assert not check_command((math.nan, 0, 0, 0, 0), BRAKE, [], LOT).safe


def test_icoil_executes_co_where_ils_command_is_unsafe(tmp_path):
    model = tiny_il_checkpoint(tmp_path / "m.pt")
    boxes = [Box(x=-0.45, y=0.9, yaw=0.0, length_m=0.2, width_m=0.2, id="a"),   # 0.05 m ahead of the bumper
             Box(x=-1.16, y=0.9, yaw=0.0, length_m=0.2, width_m=0.2, id="b")]   # 0.01 m behind it
    task = ParkingTask(goal=Pose2D(x=0.25, y=-0.67, yaw=math.pi / 2), lot=LOT)
    hsa = HSAConfig(lambda_=1e9, initial_mode=Mode.IL, window_frames=5)       # HSA always says IL
    guarded, bare = ICOILPolicy(model, hsa=hsa), ICOILPolicy(model, hsa=hsa, shield=None)
    rng = np.random.default_rng(1)
    seen = {True: 0, False: 0}
    for i in range(40):
        stamp = (i + 1) * 50_000_000
        bev = msgs.image(rng.integers(0, 255, (160, 160, 3), dtype=np.uint8), stamp, "base_link")
        f = Frame(stamp_ns=stamp, ego=EGO, boxes=boxes, task=task, bev=bev)
        d, d_bare = guarded.decide(f), bare.decide(f)
        safe = check_command(EGO, d_bare.command, boxes, LOT).safe
        seen[safe] += 1
        assert d_bare.mode == 0                              # the paper's rule alone: IL
        assert d.mode == (0 if safe else 1), (d.detail, d_bare.command)
        assert ("shield" in d.detail) == (not safe)
    assert seen[False] > 0 and guarded.shielded == seen[False]
    assert guarded.counters()["shielded_il_frames"] == seen[False]
