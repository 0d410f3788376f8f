"""The MPC: constraints hold on returned plans; bad starts give the safe fallback."""

import math
import time

import numpy as np
import pytest

from icoil.co.controller import COController, ParkingTask
from icoil.co.geometry import Box, Footprint, boxes_to_rows, box_distance, wall_clearance
from icoil.co.lot import LOT, parked_car, slot_goal
from icoil.co.mpc import MPC, MPCConfig

CFG = MPCConfig()
FP = Footprint()


def straight_ref(x0, y, v=0.35, H=CFG.horizon, dt=CFG.dt_s):
    ref = np.zeros((H, 5))
    ref[:, 0] = x0 + v * dt * np.arange(1, H + 1)
    ref[:, 1], ref[:, 2], ref[:, 4] = y, 1.0, v
    return ref


def assert_plan_safe(res, boxes, tol=CFG.constraint_tol_m):
    rows = boxes_to_rows(boxes)
    s = res.states
    for k in range(1, len(s)):
        c = FP.circles_world(s[k, 0], s[k, 1], s[k, 2])
        moved = rows.copy()
        moved[:, 0:2] += k * CFG.dt_s * rows[:, 6:8]
        d = box_distance(c[:, 0], c[:, 1], moved)
        assert d.min() >= FP.circle_radius_m + CFG.d_safe_m - tol, (k, d.min())
    assert wall_clearance(FP, s[1:, 0], s[1:, 1], s[1:, 2], LOT).min() >= CFG.wall_margin_m - tol


@pytest.fixture(scope="module", params=["fatrop", "ipopt"])
def mpc(request):
    return MPC(MPCConfig(solver=request.param, fallback_solver=False))


def test_stops_before_obstacle_on_the_reference(mpc):
    mpc.reset()
    boxes = [Box(x=-0.2, y=0.52, yaw=0.0, length_m=0.2, width_m=0.2)]
    state = np.array([-1.0, 0.5, 0.0, 0.2, 0.0])
    for _ in range(25):
        res = mpc.solve(state, straight_ref(state[0], 0.5), boxes, LOT, 1)
        assert res.ok, res.status
        assert_plan_safe(res, boxes)
        state = res.states[1]
    assert res.solver == mpc.cfg.solver


def test_moving_obstacle_predicted_and_avoided(mpc):
    mpc.reset()
    walker = Box(x=0.0, y=0.0, yaw=0.0, length_m=0.12, width_m=0.12, vy=0.15, kind="ped")
    state = np.array([-0.9, 0.6, 0.0, 0.3, 0.0])
    for k in range(30):
        boxes = [walker.at(k * CFG.dt_s), parked_car(4, 1), parked_car(6, 2)]
        res = mpc.solve(state, straight_ref(state[0], 0.6), boxes, LOT, 1)
        assert res.ok, res.status
        assert_plan_safe(res, boxes)
        state = res.states[1]


def test_reverse_near_parked_cars_and_wall(mpc):
    mpc.reset()
    goal = slot_goal(5)
    boxes = [parked_car(4, 1), parked_car(6, 2)]
    state = np.array([goal.x, goal.y + 0.4, goal.yaw, 0.0, 0.0])
    H = CFG.horizon
    ref = np.zeros((H, 5))
    ref[:, 0], ref[:, 2], ref[:, 3], ref[:, 4] = goal.x, 0.0, 1.0, -0.2
    ref[:, 1] = np.maximum(goal.y - 0.2, state[1] - 0.2 * CFG.dt_s * np.arange(1, H + 1))  # past the wall
    res = mpc.solve(state, ref, boxes, LOT, -1)
    assert res.ok, res.status
    assert_plan_safe(res, boxes)
    assert np.all(res.states[1:, 3] <= 1e-6)


def test_infeasible_start_gives_safe_fallback(mpc):
    box = Box(x=0.0, y=0.5, yaw=0.0, length_m=0.4, width_m=0.3)
    state = np.array([-0.1, 0.5, 0.0, 0.2, 0.0])           # car overlaps the box
    res = mpc.solve(state, straight_ref(state[0], 0.5), [box], LOT, 1)
    assert not res.ok and res.status == "infeasible_start"
    res = mpc.solve(np.array([math.nan, 0.5, 0.0, 0.0, 0.0]), straight_ref(0.0, 0.5), [], LOT, 1)
    assert not res.ok


def test_a_box_a_little_into_the_car_at_the_start_lets_it_back_away_never_deeper(mpc):
    """Perception put a parked car's box 1.5 cm into the standing car's nose (the car is not
    touching it, or the episode would have ended). Refusing to move left the car braking
    beside it until the timeout (bench easy seed 1007); held to no deeper than now, the car
    backs away, and a reference into the box gets no plan that goes deeper."""
    from icoil.co.geometry import footprint_clearance

    nose = FP.circle_offsets_m[-1] + FP.circle_radius_m      # rear axle to the covering circles' front
    box = Box(x=nose - 0.015 + 0.15, y=0.5, yaw=0.0, length_m=0.3, width_m=0.3)
    rows = boxes_to_rows([box])
    state = np.array([0.0, 0.5, 0.0, 0.0, 0.0])
    c0 = float(footprint_clearance(FP, state[:1], state[1:2], state[2:3], rows)[0])
    assert -0.02 < c0 < -0.01
    H = CFG.horizon
    back = np.zeros((H, 5))
    back[:, 0] = -0.2 * CFG.dt_s * np.arange(1, H + 1)
    back[:, 1], back[:, 2], back[:, 4] = 0.5, 1.0, -0.2
    mpc.reset()
    res = mpc.solve(state, back, [box], LOT, -1)
    assert res.ok, res.status
    c = footprint_clearance(FP, res.states[1:, 0], res.states[1:, 1], res.states[1:, 2], rows)
    assert c.min() >= c0 - CFG.constraint_tol_m and c[-1] > 0.05     # out, never deeper on the way
    mpc.reset()
    res = mpc.solve(state, straight_ref(0.0, 0.5), [box], LOT, 1)
    if res.ok:
        c = footprint_clearance(FP, res.states[1:, 0], res.states[1:, 1], res.states[1:, 2], rows)
        assert c.min() >= c0 - CFG.constraint_tol_m
    deep = Box(x=nose - 0.08 + 0.15, y=0.5, yaw=0.0, length_m=0.3, width_m=0.3)   # 8 cm in: refused
    assert mpc.solve(state, back, [deep], LOT, -1).status == "infeasible_start"


def test_a_pedestrian_already_inside_d_safe_stops_the_car_even_if_predicted_to_leave(mpc):
    """Bench normal 1004 (recorded, 9.55 s): a pedestrian that had stopped 2 cm (covering-circle
    metric) off the car's front, its velocity still estimated 0.09 m/s away. Holding that pair to
    "no closer than now" let the car creep on, and its rectangle's corner hit the pedestrian. A
    pedestrian inside d_safe now fails the solve at once (the controller brakes, no solver time
    spent); a parked car box there is still only held to no closer than now."""
    state = np.array([0.629, 0.286, 0.776, 0.231, 0.0])
    ped = Box(x=1.1087, y=0.5123, yaw=0.0, length_m=0.12, width_m=0.12, vx=0.09, vy=-0.01, kind="pedestrian")
    cars = [Box(x=0.722, y=-0.486, yaw=1.564, length_m=0.46, width_m=0.29, kind="parked_car")]
    H = CFG.horizon
    ref = np.zeros((H, 5))
    k = np.arange(1, H + 1)
    ref[:, 0] = state[0] + 0.2 * CFG.dt_s * k * math.cos(0.8)
    ref[:, 1] = state[1] + 0.2 * CFG.dt_s * k * math.sin(0.8)
    ref[:, 2], ref[:, 3], ref[:, 4] = math.cos(0.8), math.sin(0.8), 0.2
    mpc.reset()
    res = mpc.solve(state, ref, [ped] + cars, LOT, 1)
    assert not res.ok and res.status == "pedestrian_within_d_safe" and res.solver == "none"  # brake now
    back = ref.copy()                       # a segment leading away (reverse): solved, relaxed
    back[:, 0] = state[0] - 0.1 * CFG.dt_s * k * math.cos(0.776)
    back[:, 1] = state[1] - 0.1 * CFG.dt_s * k * math.sin(0.776)
    back[:, 4] = -0.1
    mpc.reset()
    assert mpc.solve(state * np.array([1, 1, 1, 0, 1]), back, [ped] + cars, LOT, -1).status != "pedestrian_within_d_safe"
    still = Box(x=1.1087, y=0.5123, yaw=0.0, length_m=0.12, width_m=0.12, kind="parked_car")
    mpc.reset()
    res = mpc.solve(state, ref, [still] + cars, LOT, 1)
    assert res.solver == mpc.cfg.solver and res.status != "pedestrian_within_d_safe"  # solved, relaxed


def test_a_start_closer_to_a_wall_than_the_margin_may_still_move_away(mpc):
    """Bench hard 1017 (recorded): odometry noise left a front corner 3 mm off the lot's top
    wall, inside the MPC's 1 cm wall margin, and every solve failed for 40 s. The margin for such
    a start is what it has (no closer than now), so the car backs away."""
    state = np.array([-0.342, 1.388, 0.883, 0.0, 0.0])
    c = float(wall_clearance(FP, state[:1], state[1:2], state[2:3], LOT).min())
    assert 0.0 < c < CFG.wall_margin_m
    H = CFG.horizon
    ref = np.zeros((H, 5))
    k = np.arange(1, H + 1)
    ref[:, 0] = state[0] - 0.15 * CFG.dt_s * k * math.cos(state[2])
    ref[:, 1] = state[1] - 0.15 * CFG.dt_s * k * math.sin(state[2])
    ref[:, 2], ref[:, 3], ref[:, 4] = math.cos(state[2]), math.sin(state[2]), -0.15
    mpc.reset()
    res = mpc.solve(state, ref, [], LOT, -1)
    assert res.ok, res.status
    w = wall_clearance(FP, res.states[1:, 0], res.states[1:, 1], res.states[1:, 2], LOT)
    assert w.min() >= c - 0.002 and w[-1] > CFG.wall_margin_m and res.states[-1, 3] < -0.05


def test_controller_brakes_on_infeasible_start_and_bad_input():
    ctl = COController()
    task = ParkingTask(goal=slot_goal(5), lot=LOT)
    boxes = [parked_car(4, 1), parked_car(6, 2), Box(x=-1.0, y=1.0, yaw=0.0, length_m=0.46, width_m=0.29)]
    cmd, st = ctl.step(0, (-1.1, 1.0, 0.0, 0.1, 0.0), boxes, task)
    assert cmd.brake == 1.0 and cmd.throttle == 0.0 and not st.mpc_ok
    cmd, st = ctl.step(50_000_000, (math.nan, 1.0, 0.0, 0.0, None), boxes, task)
    assert cmd.brake == 1.0 and cmd.throttle == 0.0 and st.phase == "invalid_input"


def test_deadline_runner_abandons_a_stuck_call_and_goes_on():
    import threading
    import time

    from icoil.co.deadline import DeadlineRunner
    from icoil.co.errors import SolveTimeoutError

    runner, release = DeadlineRunner("t"), threading.Event()
    assert runner.run(lambda: 41 + 1, 1.0) == 42
    t0 = time.perf_counter()
    with pytest.raises(SolveTimeoutError):
        runner.run(lambda: release.wait(30.0), 0.05)
    assert time.perf_counter() - t0 < 5.0 and runner.abandoned == 1
    assert runner.run(lambda: "fresh worker", 1.0) == "fresh worker"  # the stuck one is not reused
    with pytest.raises(ZeroDivisionError):
        runner.run(lambda: 1 / 0, 1.0)
    release.set()


def test_a_solve_past_its_wall_time_bound_is_abandoned_and_the_other_solver_takes_over():
    import dataclasses

    boxes = [parked_car(3)]
    state = np.array([0.6, 1.4, 0.0, 0.0, 0.0])
    ref = straight_ref(0.6, 1.4)
    m = MPC(MPCConfig(max_solve_s=1e-6))           # no solver call finishes in a microsecond
    res = m.solve(state, ref, boxes, LOT, solver="fatrop")
    assert not res.ok and res.status == "solver_timeout" and m.benched == {"fatrop"}
    assert m.solver_timeouts == 1
    m.cfg = dataclasses.replace(m.cfg, max_solve_s=30.0)
    res = m.solve(state, ref, boxes, LOT)              # fatrop is benched: IPOPT answers
    assert res.ok and res.solver == "ipopt"
    m.cfg = dataclasses.replace(m.cfg, max_solve_s=1e-6)
    assert m.solve(state, ref, boxes, LOT).status == "solver_timeout"
    assert m.benched == {"fatrop", "ipopt"}
    res = m.solve(state, ref, boxes, LOT)
    assert not res.ok and res.status == "no_solver"     # the controller brakes on not-ok


def test_a_dropped_solver_is_built_afresh_after_the_retry_time():
    """A host loaded past the bound once must not leave the controller without a solver for
    good (bench hard 1202-1206: both dropped, every later episode of the process braked for
    60 s): ``solver_retry_s`` later a fresh instance answers; past ``max_abandoned_calls``
    abandoned calls it does not come back."""
    import dataclasses

    boxes, state, ref = [parked_car(3)], np.array([0.6, 1.4, 0.0, 0.0, 0.0]), straight_ref(0.6, 1.4)
    m = MPC(MPCConfig(max_solve_s=1e-6, solver_retry_s=0.3, max_abandoned_calls=3))

    def drop_both():  # (one call may time out on both: the fallback runs within the same call)
        for _ in range(3):
            if m.benched == {"fatrop", "ipopt"}:
                break
            assert m.solve(state, ref, boxes, LOT).status == "solver_timeout"
        assert m.benched == {"fatrop", "ipopt"}
        assert m.solve(state, ref, boxes, LOT).status == "no_solver"
    drop_both()
    assert m._runner.abandoned == 2
    time.sleep(0.35)
    m.cfg = dataclasses.replace(m.cfg, max_solve_s=30.0)              # the load has passed
    res = m.solve(state, ref, boxes, LOT)
    assert res.ok and res.solver == "fatrop" and m.benched == set()   # both back, fresh
    m.cfg = dataclasses.replace(m.cfg, max_solve_s=1e-6)
    drop_both()
    assert m._runner.abandoned == 4
    time.sleep(0.35)
    assert m.solve(state, ref, boxes, LOT).status == "no_solver"       # too many abandoned: not again


def test_the_controller_does_not_switch_to_the_next_segment_far_from_the_cusp():
    """Bench hard 1019 (every campaign, both methods): the start lay on the line across the
    first segment's end tangent, 2 m from the cusp, so "within 5 cm of the cusp along its
    tangent" held there and the stopped car switched to the final reverse segment at the start
    and stood for 60 s. The switch now also needs the car near the segment's end."""
    from icoil.co.planner import PathSegment, ReferencePath
    t = np.linspace(0.0, 1.0, 41)
    # a forward segment from (0, 0) curving to (1.5, 1.5), its end heading -45 deg: the start is
    # on the line through the end across that heading
    xs, ys = 1.5 * np.sin(0.5 * math.pi * t), 1.5 * (1 - np.cos(0.5 * math.pi * t))
    yaw = np.unwrap(np.arctan2(np.gradient(ys), np.gradient(xs)))
    seg0_pts = np.column_stack([xs, ys, yaw])
    seg0_pts[-1, 2] = -math.pi / 4
    s0 = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    seg1_pts = np.column_stack([np.linspace(1.5, 1.5, 5), np.linspace(1.5, 1.3, 5), np.full(5, -math.pi / 4)])
    path = ReferencePath(segments=(PathSegment(1, seg0_pts, s0),
                                   PathSegment(-1, seg1_pts, np.linspace(0.0, 0.2, 5))))
    from icoil.co.geometry import LotBounds, Pose2D
    task = ParkingTask(goal=Pose2D(x=1.5, y=1.3, yaw=-math.pi / 4),
                       lot=LotBounds(x_min=-2.5, x_max=2.5, y_min=-0.8, y_max=2.5))
    ctl = COController()
    ctl.path, ctl._task, ctl._last_plan_ns = path, task, 0
    ctl.step(1_000_000, (0.0, 0.0, 0.0, 0.0, 0.0), [], task)
    assert ctl.segment == 0
    ctl.step(2_000_000, (1.5, 1.5, -math.pi / 4, 0.0, 0.0), [], task)   # at the cusp: switch
    assert ctl.segment == 1
