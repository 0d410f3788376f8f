"""The twin on the key space: lockstep, compute latency, bad and missing commands, records."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from keyspace import msgs, topics
from keyspace.node import Node
from twin.config import TwinConfig
from twin.node import TwinNode, TwinNodeConfig, due_command
from twin.scenarios import make_scenario
from twin.sim import TwinSim


class ScriptedController:
    """Answers every odometry frame with ``command(frame_index)``; ``delay_s`` of compute time."""

    def __init__(self, node: Node, command, delay_s: float = 0.0, stop_after: int | None = None):
        self.pub = node.create_publisher(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename)
        self.command, self.delay_s, self.stop_after, self.frames = command, delay_s, stop_after, 0
        node.create_subscription(topics.ODOM.resolve("/twin"), topics.ODOM.typename, self.on_odom)

    def on_odom(self, msg, info):
        i = self.frames
        self.frames += 1
        if self.stop_after is not None and i >= self.stop_after:
            return
        if self.delay_s:
            time.sleep(self.delay_s)
        self.pub.publish(self.command(i, msgs.stamp_ns(msg.header)))


def run(zenoh_config, command, *, timeout_s=2.0, delay_s=0.0, stop_after=None, cameras=False,
        latency="zero", level="easy", seed=1, extra=None):
    config = TwinConfig().override("judge", timeout_s=timeout_s)
    with Node("twin", "/twin", config=zenoh_config) as tn, Node("ctl", "/twin", config=zenoh_config) as cn, \
            TwinSim(config) as sim:
        ctl = ScriptedController(cn, command, delay_s, stop_after)
        twin = TwinNode(sim, tn, TwinNodeConfig(lockstep=True, compute_latency=latency, cameras=cameras,
                                                command_wait_s=0.5))
        if extra:
            extra(cn)
        time.sleep(0.4)
        record = twin.run_episode(make_scenario(level, seed, config=config))
        return record, twin, ctl


def drive(i, stamp):
    return msgs.vehicle_control(stamp, throttle=0.3, steer=0.4)


def test_lockstep_with_zero_latency_is_bit_exact(zenoh_config):
    a, _, _ = run(zenoh_config, drive)
    b, _, _ = run(zenoh_config, drive)
    assert a.trajectory_hash == b.trajectory_hash
    assert a.sim_time_s == pytest.approx(2.0) and a.outcome == "timeout"


def test_measured_compute_latency_delays_the_command(zenoh_config):
    """A controller that takes 30 ms per frame moves the car later than an instant one."""
    def go(i, stamp):  # first command of the episode is full throttle; then keep it
        return msgs.vehicle_control(stamp, throttle=1.0)

    fast, _, _ = run(zenoh_config, go, timeout_s=0.5, latency="measured")
    slow, _, _ = run(zenoh_config, go, timeout_s=0.5, latency="measured", delay_s=0.03)
    zero, _, _ = run(zenoh_config, go, timeout_s=0.5, latency="zero", delay_s=0.03)
    d = lambda r: math.dist(r.start_pose[:2], _final_xy(r))  # noqa: E731
    assert d(slow) < d(fast) - 0.002, (d(slow), d(fast))
    assert d(zero) >= d(fast) - 1e-3


def test_measured_latency_starts_when_the_frame_is_on_the_wire(zenoh_config, monkeypatch):
    """The twin's own rendering is not the car's latency: an instant controller's measured
    latency stays below the time the twin takes to render and publish a frame with its four
    cameras (it used to include it: a slow host made the same controller drive frames late)."""
    publish_ns = []
    orig = TwinNode.publish_frame

    def timed(self, status):
        t0 = time.perf_counter_ns()
        orig(self, status)
        publish_ns.append(time.perf_counter_ns() - t0)
    monkeypatch.setattr(TwinNode, "publish_frame", timed)
    record, twin, _ = run(zenoh_config, drive, timeout_s=0.5, latency="measured", cameras=True)
    assert len(twin.latencies_ns) >= 10
    # the controller answers the odometry, published last, in well under a rendered frame
    assert np.median(twin.latencies_ns) < np.median(publish_ns), (np.median(twin.latencies_ns), np.median(publish_ns))
    fields = twin._latency_fields()
    assert 0 <= fields["latency_p50_ms"] <= fields["latency_max_ms"]
    assert record.command_latency_ms == (fields["latency_p50_ms"], fields["latency_max_ms"])  # in the record
    assert record.to_dict()["command_latency_ms"] == {"p50": fields["latency_p50_ms"], "max": fields["latency_max_ms"]}


def test_a_newer_command_supersedes_an_older_one_still_in_flight():
    """Latency that falls (a 200 ms answer, then a 20 ms one): the newer command acts first and
    the older one, due later, never acts (it used to, after the newer one)."""
    ms, frame, sub = 1_000_000, 50_000_000, 10
    old, new = object(), object()
    pending = [(200 * ms, old), (50 * ms + 20 * ms, new)]  # frame 0's answer, then frame 1's
    assert due_command(pending, 0, frame, sub) == (None, pending)  # nothing due in frame 0
    switch, pending = due_command(pending, 50 * ms, frame, sub)
    assert switch == (4, new) and pending == []  # 20 ms into frame 1 = substep 4 of 10; old dropped
    for t in (100, 150, 200, 250):
        assert due_command(pending, t * ms, frame, sub) == (None, [])
    # in arrival order and both due in one frame: the newest wins, at its own substep
    a, b = object(), object()
    assert due_command([(10 * ms, a), (30 * ms, b)], 0, frame, sub) == ((6, b), [])
    # not yet due: kept, behind the one that acts now
    c = object()
    assert due_command([(10 * ms, a), (120 * ms, c)], 0, frame, sub) == ((2, a), [(120 * ms, c)])


def _final_xy(record):
    gx, gy, _ = record.goal_pose
    return record.__dict__.get("_final_xy", None) or _FINAL[record.trajectory_hash]


_FINAL: dict[str, tuple[float, float]] = {}


@pytest.fixture(autouse=True)
def _remember_final_poses(monkeypatch):
    """Capture the ego's final position of each episode (records hold the error, not the pose)."""
    orig = TwinSim.episode_record

    def rec(self):
        r = orig(self)
        s = self.ego_state()
        _FINAL[r.trajectory_hash] = (s.x_m, s.y_m)
        return r
    monkeypatch.setattr(TwinSim, "episode_record", rec)


def test_bad_commands_are_counted_and_the_twin_goes_on(zenoh_config):
    def bad_then_good(i, stamp):
        if i % 4 == 1:
            return msgs.vehicle_control(stamp, throttle=float("nan"))
        if i % 4 == 2:
            return msgs.vehicle_control(stamp, throttle=3.0)  # out of range
        return drive(i, stamp)

    record, twin, ctl = run(zenoh_config, bad_then_good)
    assert twin.inbox.invalid >= 10 and twin.inbox.invalid == twin.missed_commands
    assert record.outcome == "timeout" and record.sim_time_s == pytest.approx(2.0)


def test_malformed_payload_is_counted(zenoh_config):
    with Node("twin", "/twin", config=zenoh_config) as tn, Node("ctl", "/twin", config=zenoh_config) as cn, \
            TwinSim(TwinConfig().override("judge", timeout_s=1.0)) as sim:
        twin = TwinNode(sim, tn, TwinNodeConfig(lockstep=False, cameras=False))
        raw = cn.session.declare_publisher(twin.s_cmd.key)
        time.sleep(0.4)
        th = threading.Thread(target=twin.run_episode, args=(make_scenario("easy", 2),))
        th.start()
        for _ in range(5):
            raw.put(b"\x00\x01\x00\x00nonsense")
            time.sleep(0.05)
        th.join(timeout=10)
        raw.undeclare()
        assert twin.s_cmd.stats()["malformed"] == 5
        assert not th.is_alive()


def test_commands_stopping_brakes_the_car_and_the_episode_goes_on(zenoh_config):
    record, twin, _ = run(zenoh_config, lambda i, s: msgs.vehicle_control(s, throttle=0.6), timeout_s=3.0,
                          stop_after=10)
    assert twin.missed_commands == 60 - 10
    assert record.stale_command_frames > 30  # braked after the 0.5 s command timeout
    assert record.outcome == "timeout"


def test_frame_topics_and_camera_info(zenoh_config):
    got = {}
    with Node("viewer", "/twin", config=zenoh_config) as vn:
        for spec, cam in ((topics.CAMERA_IMAGE, "front"), (topics.CAMERA_INFO, "rear"), (topics.GT_DETECTIONS, None),
                          (topics.PARKING_TASK, None), (topics.EPISODE_STATUS, None), (topics.TF_STATIC, None),
                          (topics.CLOCK, None), (topics.GT_OBJECT_ODOM, None)):
            vn.create_subscription(spec.resolve("/twin", cam, object_id="obj1"), spec.typename,
                                   lambda m, i, n=spec.name: got.setdefault(n, m))
        record, _, _ = run(zenoh_config, drive, timeout_s=0.3, cameras=True)
        time.sleep(0.3)
    img = msgs.image_array(got[topics.CAMERA_IMAGE.name])
    assert img.ndim == 3 and img.shape[2] == 3 and img.std() > 1
    info = got[topics.CAMERA_INFO.name]
    assert info.k[0] > 0 and info.k[8] == 1 and info.header.frame_id == "twin/rear_optical"
    assert len(got[topics.GT_DETECTIONS.name].detections) == 3
    task = got[topics.PARKING_TASK.name]
    assert (task.goal.x, task.goal.y) == pytest.approx((0.25, -0.67))
    tf = got[topics.TF_STATIC.name]
    assert {t.child_frame_id for t in tf.transforms} == {f"twin/{c}_optical" for c in topics.CAMERAS}
    assert got[topics.EPISODE_STATUS.name].level == "easy"
    truth = got[topics.GT_OBJECT_ODOM.name]
    assert truth.header.frame_id == "twin/odom" and truth.child_frame_id.startswith("twin/obj")


def test_icoil_twin_cli_writes_the_record(tmp_path, peer_env):
    out = tmp_path / "rec.json"
    proc = subprocess.run([sys.executable, "-m", "keyspace.cli_main", "twin", "--level", "easy", "--seed", "4",
                           "--timeout", "0.5", "--no-cameras", "--out", str(out)],
                          capture_output=True, text=True, env=peer_env, timeout=60)
    assert proc.returncode == 1, proc.stderr  # no controller: the car stays put and times out
    assert "seed 4 easy: timeout" in proc.stdout
    rec = json.loads(out.read_text())
    assert rec["outcome"] == "timeout" and rec["seed"] == 4 and rec["level"] == "easy"
    assert set(rec["final_pose_error"]) == {"position_m", "heading_deg"} and rec["parking_time_s"] is None
