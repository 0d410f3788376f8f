"""The CO controller on the key space: parks the twin, survives bad boxes, sees only topics."""

from __future__ import annotations

import math
import threading
import time

import pytest

from keyspace import msgs, topics
from keyspace.node import Node
from icoil.co.node import COPolicy
from icoil.controller_node import NO_TASK, ControllerNode, ControllerNodeConfig, TaskInput
from twin.config import TwinConfig
from twin.node import TwinNode, TwinNodeConfig
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from ..helpers import parking_task_msg


def test_co_node_parks_the_twin_in_lockstep(zenoh_config):
    with Node("twin", "/twin", config=zenoh_config) as tn, Node("co", "/twin", config=zenoh_config) as cn, \
            TwinSim(TwinConfig()) as sim:
        ctl = ControllerNode(cn, COPolicy(), ControllerNodeConfig(namespace="/twin"))
        worker = threading.Thread(target=ctl.run, daemon=True)
        worker.start()
        twin = TwinNode(sim, tn, TwinNodeConfig(lockstep=True, cameras=False, command_wait_s=5.0))
        time.sleep(0.4)
        try:
            record = twin.run_episode(make_scenario("easy", 11))
            ego = sim.ego_state()
            aim = ctl.task.goal  # where the controller aimed: the slot centre (docs/co.md)
        finally:
            ctl.stop()
            worker.join(5)
    assert record.outcome == "success", record
    assert record.collisions == () and twin.missed_commands == 0
    assert math.hypot(ego.x_m - aim.x, ego.y_m - aim.y) < 0.05 and record.heading_error_deg < 10
    # the twin's goal lies 6.5 cm deeper in the slot than the aim
    assert 0.0 < record.position_error_m < 0.12


def _boxes(stamp, nan=False):
    dets = [msgs.detection(stamp, "odom", -0.25, -0.42, math.pi / 2, 0.46, 0.29, "parked_car", 1.0, "1"),
            msgs.detection(stamp, "odom", 0.75, -0.42, math.pi / 2, 0.46, 0.29, "parked_car", 1.0, "2")]
    if nan:
        dets.append(msgs.detection(stamp, "odom", float("nan"), 0.3, 0.0, 0.1, 0.1, "pedestrian", 1.0, "9"))
    return msgs.detection_array(stamp, "odom", dets)


def drive_frames(zenoh_config, boxes_flag: str, n: int = 6, nan_at: int | None = None, policy=None,
                 on_command=None, on_odom=None, keep_decisions=0, **cfg):
    """Feed n frames by hand; return the controller's commands and the node. No answer
    deadline and no latency compensation unless given: these tests compare commands, and a
    solver built in the first frame would be answered by the deadline's brake, a measured
    latency moves CO's predicted start by the host's timing."""
    cfg.setdefault("answer_deadline_s", None)
    cfg.setdefault("compensate_latency", False)
    box_topic = (topics.GT_DETECTIONS if boxes_flag == "ground-truth" else topics.DETECTIONS).resolve("/twin")
    with Node("feeder", "/twin", config=zenoh_config) as fn, Node("co", "/twin", config=zenoh_config) as cn:
        ctl = ControllerNode(cn, policy or COPolicy(), ControllerNodeConfig(namespace="/twin", boxes=boxes_flag,
                                                                             inputs_wait_s=1.0, **cfg))
        ctl.keep_decisions = keep_decisions
        cmds = cn.create_subscription(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename,
                                      on_command)
        p_task = fn.create_publisher(topics.PARKING_TASK.resolve("/twin"), topics.PARKING_TASK.typename)
        p_box = fn.create_publisher(box_topic, topics.GT_DETECTIONS.typename)
        p_odom = fn.create_publisher(topics.ODOM.resolve("/twin"), topics.ODOM.typename)
        worker = threading.Thread(target=ctl.run, daemon=True)
        worker.start()
        time.sleep(0.5)
        p_task.publish(parking_task_msg())
        time.sleep(0.2)
        out = []
        for i in range(n):
            stamp = (i + 1) * 50_000_000
            p_box.publish(_boxes(stamp, nan=(i == nan_at)))
            before = cmds.received
            if on_odom is not None:
                on_odom(stamp)
            p_odom.publish(msgs.odometry(stamp, -1.2, 0.9, 0.0, 0.0, 0.0))
            got = cmds.wait(5.0, after=before)
            assert got is not None, f"no command for frame {i}"
            out.append(got[0])
        ctl.stop()
        worker.join(5)
        return out, ctl


def test_nan_box_is_rejected_and_the_node_goes_on(zenoh_config):
    cmds, ctl = drive_frames(zenoh_config, "ground-truth", n=4, nan_at=1)
    assert ctl.estimator.invalid == 1 and ctl.errors == 0
    assert all(msgs.stamp_ns(c.header) == (i + 1) * 50_000_000 for i, c in enumerate(cmds))
    assert cmds[-1].throttle > 0  # still driving after the bad frame


def test_box_source_only_picks_the_topic(zenoh_config):
    a, _ = drive_frames(zenoh_config, "ground-truth", n=3)
    b, _ = drive_frames(zenoh_config, "perception", n=3)
    key = lambda c: (round(c.throttle, 3), round(c.steer, 3), round(c.brake, 3), c.reverse)  # noqa: E731
    assert [key(c) for c in a] == [key(c) for c in b]


def test_no_task_means_brake(zenoh_config):
    with Node("feeder", "/twin", config=zenoh_config) as fn, Node("co", "/twin", config=zenoh_config) as cn:
        ctl = ControllerNode(cn, COPolicy(), ControllerNodeConfig(namespace="/twin"))
        cmds = cn.create_subscription(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename)
        p_odom = fn.create_publisher(topics.ODOM.resolve("/twin"), topics.ODOM.typename)
        worker = threading.Thread(target=ctl.run, daemon=True)
        worker.start()
        time.sleep(0.4)
        p_odom.publish(msgs.odometry(50_000_000, 0, 0, 0, 0, 0))
        got = cmds.wait(5.0, after=0)
        ctl.stop()
        worker.join(5)
    assert got is not None and got[0].brake == pytest.approx(1.0) and got[0].throttle == 0


def test_a_new_episodes_first_frame_waits_for_its_own_task(zenoh_config):
    """Twin episodes start again at 0.05 s and publish their task just before the first
    odometry, on another subscription: if the odometry comes first, the last episode's task
    (stamped seconds later) must not be driven to; the frame brakes, the next has the new task."""
    S = 1_000_000_000
    with Node("feeder", "/twin", config=zenoh_config) as fn, Node("co", "/twin", config=zenoh_config) as cn:
        ctl = ControllerNode(cn, COPolicy(), ControllerNodeConfig(namespace="/twin", boxes="ground-truth",
                                                                  answer_deadline_s=None,
                                                                  compensate_latency=False))
        ctl.keep_decisions = 10
        cmds = cn.create_subscription(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename)
        p_task = fn.create_publisher(topics.PARKING_TASK.resolve("/twin"), topics.PARKING_TASK.typename)
        p_box = fn.create_publisher(topics.GT_DETECTIONS.resolve("/twin"), topics.GT_DETECTIONS.typename)
        p_odom = fn.create_publisher(topics.ODOM.resolve("/twin"), topics.ODOM.typename)
        worker = threading.Thread(target=ctl.run, daemon=True)
        worker.start()
        time.sleep(0.5)

        def frame(stamp):
            p_box.publish(_boxes(stamp))
            before = cmds.received
            p_odom.publish(msgs.odometry(stamp, -1.2, 0.9, 0.0, 0.0, 0.0))
            got = cmds.wait(5.0, after=before)
            assert got is not None, f"no command for frame {stamp}"
            for _ in range(500):  # (the node keeps the decision just after publishing its command)
                mine = [d for s, d in ctl.decisions if s == stamp]
                if mine:
                    return mine[-1]
                time.sleep(0.01)
            raise AssertionError(f"no decision kept for frame {stamp}")

        try:
            p_task.publish(parking_task_msg(3 * S))  # episode A, 3 s in
            time.sleep(0.2)
            a = frame(3 * S + S // 20)
            b0 = frame(S // 20)                      # episode B's first frame, before B's task
            p_task.publish(parking_task_msg(S // 20))
            time.sleep(0.2)
            b1 = frame(S // 10)
        finally:
            ctl.stop()
            worker.join(5)
    assert a.detail != NO_TASK and a.command.throttle > 0
    assert b0.detail == NO_TASK and b0.command.brake == 1.0 and ctl.no_task_frames == 1
    assert b1.detail != NO_TASK and b1.command.throttle > 0


def test_a_task_from_an_earlier_episode_counts_only_until_the_next_one():
    ti = TaskInput()
    S = 1_000_000_000
    old, new = parking_task_msg(20 * S), parking_task_msg(S // 20)
    assert ti.update(old) is not None
    ti.new_episode(old, S // 20)        # stamped 20 s into the last episode: not this one's
    assert ti.task is None and ti.update(old) is None
    ti.new_episode(new, S // 10)        # a reset at which the new task is already in: kept
    assert ti.task is not None
    ti = TaskInput()                     # a task within 1 s of the frame is this episode's
    ti.new_episode(parking_task_msg(S), S // 20)
    assert ti.task is not None
    ti = TaskInput()                     # the new episode's task is bad: the last one's is not kept
    ti.update(old)
    bad = parking_task_msg(S // 20)
    bad.goal.x = float("nan")
    with pytest.raises(ValueError):
        ti.new_episode(bad, S // 20)
    assert ti.task is None and ti.bad == 1


class SlowCO(COPolicy):
    """CO on a loaded host: every decision takes ``delay_s`` more; remembers what it was told."""

    def __init__(self, delay_s: float):
        super().__init__()
        self.delay_s, self.expected, self.sent = delay_s, [], []

    def decide(self, frame):
        self.expected.append(frame.latency_ns)
        time.sleep(self.delay_s)
        return super().decide(frame)

    def command_sent(self, stamp_ns, command, latency_ns):
        self.sent.append((stamp_ns, latency_ns))
        super().command_sent(stamp_ns, command, latency_ns)


def test_the_node_measures_its_compute_latency_and_co_predicts_over_it(zenoh_config):
    """With ``compensate_latency`` each frame's odometry-in to command-out time is measured and
    handed to CO twice: before it decides, as the expected latency (the time the frame has
    waited so far plus the median of the recent decision times, once three are timed), and after, as the time the
    sent command acts (``record_sent``), so the MPC starts from where the car will be when its
    command acts."""
    slow = SlowCO(0.08)
    cmds, ctl = drive_frames(zenoh_config, "ground-truth", n=6, policy=slow, compensate_latency=True)
    assert len(slow.sent) == 6 and [s for s, _ in slow.sent] == [(i + 1) * 50_000_000 for i in range(6)]
    measured = [lat for _, lat in slow.sent]
    assert all(0.08e9 <= m for m in measured) and all(m < 0.5e9 for m in measured[1:]), measured  # (1st: builds)
    assert all(e < 0.05e9 for e in slow.expected[:3])  # under three decisions timed: the frame's own wait
    for e, m in zip(slow.expected[3:], measured[3:]):  # then the wait + the median decision time
        assert 0.08e9 <= e and abs(e - m) < 0.04e9, (slow.expected, measured)
    # CO's record of the commands in flight: each acts at its stamp + the measured latency
    acts = {s: a for s, a, _ in slow.controller._sent}
    assert acts[6 * 50_000_000] == 6 * 50_000_000 + measured[5]
    off = SlowCO(0.0)  # turned off (icoil hil): nothing measured, nothing predicted
    drive_frames(zenoh_config, "ground-truth", n=3, policy=off, compensate_latency=False)
    assert off.expected == [0, 0, 0] and off.sent == []


class StallingCO(SlowCO):
    """CO whose decision for one frame stalls ``delay_s`` (a slow failing solve on a loaded host)."""

    def __init__(self, delay_s: float, stall_stamp: int):
        super().__init__(delay_s)
        self.stall_stamp, self.commands = stall_stamp, {}
        for k in (1, 2):  # the solvers these frames use, built now: only the stalled frame is slow
            self.controller.mpc.problem(k)

    def command_sent(self, stamp_ns, command, latency_ns):
        self.commands[stamp_ns] = command
        super().command_sent(stamp_ns, command, latency_ns)

    def decide(self, frame):
        if frame.stamp_ns == self.stall_stamp:
            time.sleep(self.delay_s)
        self.expected.append(frame.latency_ns)
        return COPolicy.decide(self, frame)


def test_a_frame_answered_late_gets_a_brake_at_the_deadline_and_its_own_command_is_dropped(zenoh_config):
    """Bench seed 1207 under load: CO's solves failed at 170-290 ms beside a parked car and the
    car drove on under its last command until it hit. With ``answer_deadline_s`` the node
    brakes as soon as the deadline passes (steering held), drops the late command, says so in
    the status and counts it; CO is told what the car got."""
    stall = 3 * 50_000_000
    sent_at, got = {}, {}

    def on_command(msg, info):
        got.setdefault(msgs.stamp_ns(msg.header), []).append((msg, time.monotonic()))

    slow = StallingCO(2.0, stall)
    _, ctl = drive_frames(zenoh_config, "ground-truth", n=4, policy=slow, on_command=on_command,
                          on_odom=lambda s: sent_at.__setitem__(s, time.monotonic()), answer_deadline_s=0.3,
                          keep_decisions=10)
    time.sleep(2.5)  # the stalled decision ends meanwhile: its command must not follow
    assert sorted(got) == [(i + 1) * 50_000_000 for i in range(4)]
    assert all(len(v) == 1 for v in got.values()), {s: len(v) for s, v in got.items()}  # one answer per frame
    brake, at = got[stall][0]
    assert at - sent_at[stall] < 1.5            # at the deadline, not after the 2 s decision
    before = got[stall - 50_000_000][0][0]
    assert brake.brake == 1.0 and brake.throttle == 0.0
    assert brake.steer == before.steer and brake.reverse == before.reverse   # steering held
    assert ctl.late_answers >= 1 and ctl.episodes == [] and ctl._episode.late_frames >= 1
    late = [d for s, d in ctl.decisions if s == stall]
    assert late and late[0].detail.startswith("late: ") and late[0].command.brake == 1.0
    # CO's record of what the car got: the brake, acting at the deadline
    assert any(s == stall and 0.25e9 <= lat < 1.5e9 for s, lat in slow.sent), slow.sent
    assert slow.commands[stall] == late[0].command


def test_without_a_deadline_the_late_command_is_sent_when_it_is_ready(zenoh_config):
    stall = 2 * 50_000_000
    got = {}

    def on_command(msg, info):
        got.setdefault(msgs.stamp_ns(msg.header), []).append(msg)

    _, ctl = drive_frames(zenoh_config, "ground-truth", n=3, policy=StallingCO(0.6, stall), on_command=on_command)
    assert ctl.late_answers == 0 and len(got[stall]) == 1 and got[stall][0].throttle > 0
