"""Reference planner on the shared lot: reverse parking into slot 5 past parked cars."""

import math

import numpy as np
import pytest

from icoil.co.geometry import Box, Pose2D
from icoil.co.lot import LOT, parked_car, slot_goal
from icoil.co.planner import PlannerConfig, needs_replan, path_is_free, plan_path

BOXES = [parked_car(4, 1), parked_car(6, 2), parked_car(2, 3)]
STARTS = [(-1.5, 1.0, 0.0), (-0.7, 0.7, 0.2), (-2.0, 1.2, -0.26), (-0.6, 1.25, 0.26)]


@pytest.mark.parametrize("start", STARTS)
def test_plans_collision_free_reverse_park(start):
    goal = slot_goal(5)
    path = plan_path(Pose2D(x=start[0], y=start[1], yaw=start[2]), goal, BOXES, LOT)
    wps = path.waypoints()
    assert path_is_free(wps, BOXES, LOT)
    assert np.allclose(wps[-1, :2], [goal.x, goal.y], atol=1e-3)
    assert math.cos(wps[-1, 2] - goal.yaw) > math.cos(1e-3)
    assert path.segments[-1].direction == -1                      # reversed in
    assert len(path.segments) >= 2                                # at least one cusp
    gaps = np.hypot(np.diff(wps[:, 0]), np.diff(wps[:, 1]))
    assert gaps.max() <= PlannerConfig().spacing_m + 1e-6
    assert path.plan_time_s < 1.0


def test_needs_replan_blocked_and_strayed():
    start = Pose2D(x=-1.5, y=1.0, yaw=0.0)
    path = plan_path(start, slot_goal(5), BOXES, LOT)
    assert needs_replan(start, path, BOXES, LOT) is None
    mid = path.segments[0].xy_yaw[len(path.segments[0].s) // 2]
    blocker = Box(x=mid[0], y=mid[1], yaw=0.0, length_m=0.3, width_m=0.3, kind="car", id=9)
    assert needs_replan(start, path, BOXES + [blocker], LOT) == "blocked"
    walker = Box(x=mid[0], y=mid[1], yaw=0.0, length_m=0.12, width_m=0.12, vy=0.15, kind="ped")
    assert needs_replan(start, path, BOXES + [walker], LOT) is None   # moving: left to the MPC
    assert needs_replan(Pose2D(x=-1.5, y=1.5, yaw=0.0), path, BOXES, LOT) == "strayed"
    # and a re-plan around the blocker succeeds
    path2 = plan_path(start, slot_goal(5), BOXES + [blocker], LOT)
    assert path_is_free(path2.waypoints(), BOXES + [blocker], LOT)
