"""Closed loop on the numpy plant (a test double of the twin): CO parks in slot 5."""

import math

import pytest

from icoil.co.controller import COConfig, COController, ParkingTask
from icoil.co.geometry import Box, Footprint, boxes_to_rows, footprint_clearance, wall_clearance
from icoil.co.lot import LOT, parked_car, slot_goal
from icoil.co.lowlevel import BRAKE, Command
from icoil.co.plant import BicyclePlant
from icoil.controller_node import LatencyEstimate, deadline_brake
from twin.node import due_command

FP = Footprint()
BOXES = [parked_car(4, 1), parked_car(6, 2), parked_car(8, 3)]


def run(start, boxes_at, max_s=40.0):
    task = ParkingTask(goal=slot_goal(5), lot=LOT)
    ctl, plant = COController(), BicyclePlant(*start)
    worst = math.inf
    for i in range(int(max_s / 0.05)):
        boxes = boxes_at(i * 0.05)
        cmd, st = ctl.step(i * 50_000_000, plant.state, boxes, task)
        plant.step(cmd, 0.05)
        worst = min(worst, float(footprint_clearance(FP, plant.x, plant.y, plant.yaw, boxes_to_rows(boxes))),
                    float(wall_clearance(FP, plant.x, plant.y, plant.yaw, LOT)))
        if st.phase == "parked":
            break
    return plant, st, worst, task.goal


@pytest.mark.parametrize("start", [(-1.8, 1.1, 0.1), (-0.8, 0.8, -0.2), (-1.2, 1.25, 0.26)])
def test_parks_from_spawn(start):
    plant, st, worst, goal = run(start, lambda t: BOXES)
    assert st.phase == "parked"
    assert abs(plant.x - goal.x) < 0.05
    assert abs(math.atan2(math.sin(plant.yaw - goal.yaw), math.cos(plant.yaw - goal.yaw))) < math.radians(10)
    assert abs(plant.v) < 0.05
    assert worst > 0.0


def test_parks_with_a_walking_pedestrian_without_collision():
    def boxes_at(t):
        phase = (0.15 * t + 0.6) % 3.2 - 1.6                  # back and forth in y in [0.1, 1.7]
        y, vy = 0.1 + abs(phase), 0.15 * math.copysign(1.0, phase)
        return BOXES + [Box(x=-1.2, y=y, yaw=0.0, length_m=0.12, width_m=0.12, vy=vy, kind="ped")]
    plant, st, worst, goal = run((-1.8, 0.9, 0.0), boxes_at)
    assert worst > 0.0
    assert st.phase == "parked"


def test_parks_from_a_start_whose_neighbour_box_reaches_into_the_car():
    """Bench easy seed 1000 (recorded): stopped beside the goal's left neighbour, whose perceived
    box (12 cm off the truth) reaches 4.9 cm into the car's front. Before, the MPC refused every
    frame (infeasible_start) or the planner found no path from inside the box, and the car stood
    until the timeout; now the path leads out (backing up, the way a straight step gains
    clearance) and the car parks, never deeper into that box than at the start."""
    nb = Box(x=-0.334, y=-0.366, yaw=math.radians(89.0), length_m=0.46, width_m=0.29)
    boxes = [nb, parked_car(6, 2)]
    start = (-0.381, 0.182, math.radians(-41.1))
    c0 = float(footprint_clearance(FP, start[0], start[1], start[2], boxes_to_rows([nb])))
    assert -0.05 < c0 < -0.04
    plant, st, worst, goal = run(start, lambda t: boxes)
    assert st.phase == "parked", st
    assert worst >= c0 - 0.003
    assert math.hypot(plant.x - goal.x, plant.y - goal.y) < 0.05


def test_parks_from_a_start_4_cm_off_the_goals_neighbour():
    """Bench hard seed 1000 (recorded), its neighbour's box now right: stopped 4 cm off the
    goal's left neighbour (under the 8 cm clearance). The path used to keep that 4 cm the whole
    way and hug the car's corner; the MPC, holding d_safe on the other circles, could not follow
    and the car stood for 55 s. Now the path first leads away (its clearance ramps up to 8 cm
    over 0.3 m of path) and the car parks."""
    nb = Box(x=-0.239, y=-0.486, yaw=-1.570, length_m=0.46, width_m=0.29)
    boxes = [nb, Box(x=0.738, y=-0.494, yaw=-1.553, length_m=0.46, width_m=0.29),
             Box(x=-0.746, y=-0.479, yaw=1.570, length_m=0.46, width_m=0.29)]
    start = (-0.355, 0.147, -0.642)
    c0 = float(footprint_clearance(FP, start[0], start[1], start[2], boxes_to_rows([nb])))
    assert 0.02 < c0 < 0.05
    plant, st, worst, goal = run(start, lambda t: boxes)
    assert st.phase == "parked", st
    assert worst > 0.0


def run_delayed(start, frames, delay_s, max_s=40.0):
    """The plant applies each command ``frames`` control periods late (the vcan HIL loop:
    controller -> Zenoh -> emulated guest -> CAN -> ECU -> twin frame); the controller assumes
    ``actuation_delay_s`` = ``delay_s``."""
    return run_lockstep(start, lambda i: 50 * frames, compensate=False, max_s=max_s,
                        config=COConfig(actuation_delay_s=delay_s))


@pytest.mark.parametrize("start", [(-1.8, 1.1, 0.1), (-1.2, 1.25, 0.26)])
def test_a_two_frame_actuation_delay_is_compensated(start):
    """Commands acting 100 ms late: without compensation CO never settles (it overshoots the
    goal and corrects back and forth until the timeout, closer to the cars than it plans);
    predicting the state 0.1 s ahead under the commands in flight, it parks as without delay."""
    plant, st, worst, goal = run_delayed(start, 2, 0.0)
    assert st.phase != "parked" and worst < 0.05
    plant, st, worst, goal = run_delayed(start, 2, 0.1)
    assert st.phase == "parked", st
    assert math.hypot(plant.x - goal.x, plant.y - goal.y) < 0.03
    assert worst > 0.07


def test_the_delay_compensation_tolerates_a_frame_of_mismatch():
    """The loop's delay varies with the host's load: one frame more or less than assumed
    still parks (measured: 0.3-1.8 cm from the goal, clearance 7.7-8.7 cm)."""
    for frames, delay_s in ((3, 0.1), (1, 0.1), (2, 0.05)):
        plant, st, worst, goal = run_delayed((-0.8, 0.8, -0.2), frames, delay_s)
        assert st.phase == "parked", (frames, delay_s, st)
        assert worst > 0.06


def run_lockstep(start, latency_ms, compensate: bool, max_s=40.0, config=COConfig(), deadline_ms=None):
    """The lockstep twin's timing on the numpy plant: the command for frame i acts
    ``latency_ms(i)`` after the frame (the controller's measured compute time; a newer command
    supersedes one still in flight, ``twin.node.due_command``). With ``compensate`` the
    controller is told the latency as the node measures it: the expected one before it decides
    (``LatencyEstimate``), the actual one when the command went out. With ``deadline_ms`` an
    answer later than that is the node's deadline brake, acting at the deadline (the node's
    next frame then starts late too; not modelled here)."""
    task = ParkingTask(goal=slot_goal(5), lot=LOT)
    ctl, plant, est = COController(config), BicyclePlant(*start), LatencyEstimate()
    pending, acting, worst, st, last = [], BRAKE, math.inf, None, None
    for i in range(int(max_s / 0.05)):
        t, lat = i * 50_000_000, int(latency_ms(i) * 1e6)
        cmd, st = ctl.step(t, plant.state, BOXES, task, est.expected_ns() if compensate else 0)
        late = deadline_ms is not None and lat > deadline_ms * 1e6
        if late:
            cmd, lat = deadline_brake(last), int(deadline_ms * 1e6)
        last = cmd
        if compensate or late:  # (the node's command_sent)
            ctl.record_sent(t, cmd, lat)
        if compensate:
            est.add(lat)
        pending.append((t + lat, cmd))
        switch, pending = due_command(pending, t, 50_000_000, 10)
        if switch is None:
            plant.step(acting, 0.05)
        else:
            k, acting_next = switch
            if k:
                plant.step(acting, k * 0.005)
            acting = acting_next
            plant.step(acting, (10 - k) * 0.005)
        worst = min(worst, float(footprint_clearance(FP, plant.x, plant.y, plant.yaw, boxes_to_rows(BOXES))),
                    float(wall_clearance(FP, plant.x, plant.y, plant.yaw, LOT)))
        if st.phase == "parked":
            break
    return plant, st, worst, task.goal


def test_a_slow_controllers_measured_latency_is_compensated():
    """A host so loaded that every answer takes 200 ms (four frames; session 9's bench collision
    on normal 1171 had 140-220 ms solves): CO planning from the measured state never parks and
    touches the cars (clearance <= 0.1 cm); told its latency, it parks as on an idle host."""
    start = (-1.8, 1.1, 0.1)
    plant, st, worst, goal = run_lockstep(start, lambda i: 200, compensate=False)
    assert worst < 0.002, worst
    plant, st, worst, goal = run_lockstep(start, lambda i: 200, compensate=True)
    assert st.phase == "parked", st
    assert math.hypot(plant.x - goal.x, plant.y - goal.y) < 0.03 and worst > 0.07


def test_latency_bursts_keep_the_clearance_when_compensated():
    """30 ms answers with bursts of 140-220 ms for a second in every three (load that comes and
    goes): measured without compensation the car came within 4.3 cm of a car; with it 7.6 cm,
    near the 8 cm it keeps on an idle host."""
    burst = lambda i: (140 + 40 * ((i * 7) % 3)) if (i // 20) % 3 == 2 else 30  # noqa: E731
    plant, st, worst, goal = run_lockstep((-1.8, 1.1, 0.1), burst, compensate=False)
    assert worst < 0.05, worst
    plant, st, worst, goal = run_lockstep((-1.8, 1.1, 0.1), burst, compensate=True)
    assert st.phase == "parked" and worst > 0.07, (st, worst)


def test_the_answer_deadline_brakes_through_bursts_of_slow_answers():
    """30 ms answers with bursts of 250-350 ms one second in three, uncompensated: the car ran
    on under old commands and came within 4 cm of a car; with the node's 0.2 s answer deadline
    (the late answers replaced by a brake at the deadline) it keeps 8 cm, parked 1.2 s later."""
    burst = lambda i: (250 + 50 * ((i * 7) % 3)) if (i // 20) % 3 == 2 else 30  # noqa: E731
    plant, st, worst, goal = run_lockstep((-1.8, 1.1, 0.1), burst, compensate=False)
    assert worst < 0.05, worst
    plant, st, worst, goal = run_lockstep((-1.8, 1.1, 0.1), burst, compensate=False, deadline_ms=200)
    assert st.phase == "parked" and worst > 0.07, (st, worst)
    assert math.hypot(plant.x - goal.x, plant.y - goal.y) < 0.03


def test_a_command_superseded_in_flight_is_not_predicted_to_act():
    """A 200 ms answer, then a 20 ms one: the newer command acts first (at 70 ms), and the older,
    due at 200 ms, never acts; the prediction follows the car, not the send order."""
    ctl = COController()
    ctl.record_sent(0, Command(brake=1.0), latency_ns=200_000_000)
    ctl.record_sent(50_000_000, Command(throttle=0.5), latency_ns=20_000_000)
    acting, later = ctl._schedule(100_000_000)
    assert acting.throttle == 0.5 and later == []
    acting, later = ctl._schedule(60_000_000)  # before the newer one acts: brake (nothing acted yet)
    assert acting.brake == 1.0 and [a for a, _ in later] == [70_000_000]
    # from 0.5 m/s, predicted 100 ms ahead of t = 100 ms: the throttle holds the speed
    x, y, yaw, v, delta = ctl.predict(100_000_000, 0.0, 0.0, 0.0, 0.5, 0.0, latency_ns=100_000_000)
    assert v == pytest.approx(0.5, abs=0.01) and x == pytest.approx(0.05, abs=0.003)


def test_predict_integrates_the_commands_in_flight():
    """From a state at 0.5 m/s straight ahead: with no delay the state is unchanged; with 0.1 s
    the car rolls on under the command sent 0.1 s ago (throttle 0.5: holds 0.5 m/s) until the
    brake sent 0.05 s ago acts (3 m/s^2 x 0.05 s)."""
    ctl = COController(COConfig(actuation_delay_s=0.1))
    ctl.record_sent(0, Command(throttle=0.5))
    ctl.record_sent(50_000_000, Command(brake=1.0))
    x, y, yaw, v, delta = ctl.predict(100_000_000, 0.0, 0.0, 0.0, 0.5, 0.0)
    assert v == pytest.approx(0.5 - 3.0 * 0.05, abs=0.01)
    assert x == pytest.approx(0.5 * 0.05 + (0.5 + v) / 2 * 0.05, abs=0.003)
    assert y == pytest.approx(0.0) and yaw == pytest.approx(0.0)
    assert COController().predict(0, 1.0, 2.0, 0.3, 0.5, 0.1) == pytest.approx((1.0, 2.0, 0.3, 0.5, 0.1))


@pytest.mark.parametrize("bad", [-0.1, math.nan, 2.0])
def test_an_impossible_actuation_delay_is_refused(bad):
    with pytest.raises(ValueError, match="actuation_delay_s"):
        COConfig(actuation_delay_s=bad)
