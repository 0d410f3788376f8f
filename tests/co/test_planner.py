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


@pytest.mark.parametrize("escape_m", [0.25, 0.0])
def test_a_start_by_a_parked_car_backs_out_to_the_full_clearance(escape_m):
    """The car stopped 1 cm off the goal's left neighbour, nose towards it (where hard validation
    seed 520 got stuck). With escape_m (the default 0.25) the path has the full clearance
    everywhere beyond 0.25 m of the start; with 0 (the old rule) it may keep the start's 1 cm for the whole
    way and hugs that car, which the MPC, held to "no closer than at the start", cannot follow."""
    from icoil.co.geometry import Footprint, footprint_clearance
    from icoil.co.planner import _static_rows

    cfg = PlannerConfig(escape_m=escape_m)
    start = Pose2D(x=-0.506, y=0.081, yaw=-0.526)
    rows = _static_rows(BOXES, cfg)
    c = lambda w: footprint_clearance(Footprint(), w[:, 0], w[:, 1], w[:, 2], rows)  # noqa: E731
    assert 0.005 < float(c(np.array([[start.x, start.y, start.yaw]]))[0]) < 0.015
    wps = plan_path(start, slot_goal(5), BOXES, LOT, cfg=cfg).waypoints()
    away = np.hypot(wps[:, 0] - start.x, wps[:, 1] - start.y) > 0.26
    far = c(wps[away])
    if escape_m:
        assert far.min() >= cfg.clearance_m - 1e-6
        assert path_is_free(wps[away], BOXES, LOT)
    else:
        assert far.min() < 0.5 * cfg.clearance_m  # the old path hugs the car beyond the start
