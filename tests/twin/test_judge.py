"""The judge on placed poses (pure) and in the sim (a car placed in the goal slot)."""

import math

import pytest

from twin.config import TwinConfig
from twin.judge import Contact, Judge, footprint_in_slot
from twin.lot import goal_pose, slot_rect
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from twin.vehicle import DriveCommand

CFG = TwinConfig()
GOAL = goal_pose(CFG.lot, CFG.vehicle)
FRAME_NS = CFG.physics.frame_ns


def judge():
    return Judge(judge=CFG.judge, lot=CFG.lot, vehicle=CFG.vehicle, goal_slot=CFG.lot.goal_slot, goal=GOAL)


def hold(j, x, y, yaw, speed=0.0, frames=25, start=0, contacts_at=None):
    st = None
    for k in range(start, start + frames):
        contacts = (Contact(object_id=3, kind="parked_car"),) if k == contacts_at else ()
        st = j.update(t_ns=k * FRAME_NS, x_m=x, y_m=y, yaw_rad=yaw, speed_mps=speed, contacts=contacts)
        if st.outcome:
            break
    return st


def test_goal_pose_geometry():
    assert GOAL == pytest.approx((0.25, -0.8 + 0.08 + 0.05, math.pi / 2))
    assert footprint_in_slot(*GOAL, CFG.vehicle, slot_rect(CFG.lot, 5), margin_m=0.01)


def test_success_after_one_second_still_in_the_slot():
    j = judge()
    st = hold(j, *GOAL)
    assert st.outcome == "success" and st.sim_time_s == pytest.approx(1.0)
    assert st.parking_time_s == 0.0 and st.position_error_m == 0.0 and st.heading_error_deg == 0.0


def test_success_within_the_tolerances():
    st = hold(judge(), GOAL[0] + 0.05, GOAL[1] + 0.1, GOAL[2] + math.radians(9.0), speed=0.015)
    assert st.outcome == "success"
    assert st.heading_error_deg == pytest.approx(9.0)
    assert st.position_error_m == pytest.approx(math.hypot(0.05, 0.1))


@pytest.mark.parametrize("pose, speed, why", [
    ((GOAL[0] + 0.10, GOAL[1], GOAL[2]), 0.0, "over the east line"),
    ((GOAL[0] - 0.10, GOAL[1], GOAL[2]), 0.0, "over the west line"),
    ((GOAL[0], GOAL[1] + 0.30, GOAL[2]), 0.0, "nose out of the slot"),
    ((GOAL[0], GOAL[1], GOAL[2] + math.radians(12.0)), 0.0, "heading off"),
    ((GOAL[0], -0.25, -math.pi / 2), 0.0, "parked nose in"),
    (GOAL, 0.05, "moving"),
])
def test_failures_are_not_success(pose, speed, why):
    st = hold(judge(), *pose, speed=speed, frames=60)
    assert st.outcome is None, why


def test_hold_must_be_continuous():
    j = judge()
    assert hold(j, *GOAL, frames=19).outcome is None  # 0.9 s
    assert hold(j, *GOAL, speed=0.1, frames=1, start=19).outcome is None  # moves
    st = hold(j, *GOAL, frames=25, start=20)
    assert st.outcome == "success" and st.parking_time_s == pytest.approx(1.0)


def test_collision_wins_and_latches():
    j = judge()
    st = hold(j, *GOAL, frames=30, contacts_at=20)
    assert st.outcome == "collision" and st.collisions[0].kind == "parked_car"
    assert hold(j, *GOAL, frames=5, start=40).outcome == "collision"


def test_timeout():
    j = judge()
    j.update(t_ns=0, x_m=-1.0, y_m=1.0, yaw_rad=0.0, speed_mps=0.3)
    st = j.update(t_ns=round(CFG.judge.timeout_s * 1e9), x_m=-1.0, y_m=1.0, yaw_rad=0.0, speed_mps=0.3)
    assert st.outcome == "timeout" and st.parking_time_s is None


def test_car_placed_in_the_goal_slot_between_parked_cars_succeeds():
    with TwinSim() as sim:
        sim.reset(make_scenario("easy", 11))
        sim.place_ego(*GOAL)
        st = None
        for _ in range(40):
            sim.set_command(DriveCommand(brake=1.0))
            st = sim.step()
            if st.outcome:
                break
        rec = sim.episode_record().to_dict()
    assert st.outcome == "success", st
    assert rec["outcome"] == "success" and rec["final_pose_error"]["position_m"] < 0.01
    assert rec["final_pose_error"]["heading_deg"] < 1.0
