"""icoil resim: the demo episode, recorded by `icoil demo`, re-simulated with zero divergence;
a changed controller parameter diverges at the frame an independent re-run finds."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import pytest

from icoil.co.controller import COConfig
from icoil.co.lowlevel import Command
from icoil.co.node import COPolicy
from icoil.controller_node import NO_TASK, Frame
from icoil.inputs import BoxVelocityEstimator, parking_task
from keyspace import msgs
from keyspace.types import deserialize, serialize
from replay import open_recording
from replay.cli import resim_main
from replay.overrides import OverrideError, apply_overrides
from replay.resim import NothingToCompareError, ResimConfig, recorded_frames, resim
from replay.writer import RecordingWriter

from ..conftest import free_port

REV_SPEED = "tracking.rev_speed_mps=0.15"


@pytest.fixture(scope="module")
def demo_mcap(tmp_path_factory):
    """`icoil demo` (easy, seed 3, no cameras, the controller predicting over its measured
    latency: the re-runs must replay it) on its own router: about 7 s."""
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, "-m", "keyspace.cli_main", "demo", "--out", str(out), "--level", "easy",
                           "--seed", "3", "--no-cameras", "--mode", "co", "--boxes", "ground-truth",
                           "--latency-compensation", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    return out / "demo.mcap"


def test_resim_of_the_demo_has_zero_divergence(demo_mcap, tmp_path, capsys):
    out = tmp_path / "diff.json"
    assert resim_main([str(demo_mcap), "--mode", "co", "--ns", "/twin", "--out", str(out), "--no-progress",
                       "--tol", "0"]) == 0
    assert "no divergence" in capsys.readouterr().out
    d = json.loads(out.read_text())
    n_cmds = open_recording(demo_mcap).topics()["/twin/control/cmd"].count
    assert d["first_divergence"] is None and d["divergent_frames"] == 0
    assert d["frames"] == n_cmds > 100  # every recorded command was re-made, bit for bit


def _independent_commands(path, config):
    """A second, naive re-run: lockstep pairing by stamp (boxes and command stamped like the
    odometry), the latest task, a fresh COPolicy told the latencies the status recorded;
    (throttle, steer, brake, reverse) per frame. Where the live node answered at its deadline
    (status "late: ..."; a loaded host's first frames) the car got a full brake holding the
    last steering and gear, and the policy is told that; a frame braked before it was decided
    ("late: not decided ...") or braked for want of a task is not decided here either."""
    rec = open_recording(path)
    boxes, cmds, frames, latency, detail = {}, {}, [], {}, {}
    task = None
    for m in rec.decoded(topics=["/twin/odom", "/twin/ground_truth/detections", "/twin/parking/task",
                                 "/twin/control/cmd", "/twin/icoil/status"]):
        if m.topic == "/twin/parking/task":
            task = m.msg
        elif m.topic == "/twin/ground_truth/detections":
            boxes[msgs.stamp_ns(m.msg.header)] = m.msg
        elif m.topic == "/twin/control/cmd":
            cmds[msgs.stamp_ns(m.msg.header)] = m.msg
        elif m.topic == "/twin/icoil/status":
            latency[m.msg.frame_stamp_ns] = (m.msg.expected_latency_ns, m.msg.latency_ns)
            detail.setdefault(m.msg.frame_stamp_ns, m.msg.detail)
        else:
            frames.append((msgs.stamp_ns(m.msg.header), m.msg, task))
    policy, est = COPolicy(config), BoxVelocityEstimator()
    assert sum(1 for _, took in latency.values() if took > 0) > 100  # the live run measured them
    out, last = [], Command(brake=1.0)
    for stamp, odom, task_msg in frames:
        said = detail.get(stamp, "")
        if said == "no parking task":
            c = Command(brake=1.0)
        else:
            if not said.startswith("late: not decided"):
                x, y, yaw, v, _ = msgs.odometry_state(odom)
                f = Frame(stamp_ns=stamp, ego=(x, y, yaw, v, None), boxes=est.update(boxes[stamp]),
                          task=parking_task(task_msg), latency_ns=latency[stamp][0])
                c = policy.decide(f).command
            if said.startswith("late: "):
                c = Command(throttle=0.0, steer=last.steer, brake=1.0, reverse=last.reverse)
            policy.command_sent(stamp, c, latency[stamp][1])
        last = c
        out.append((stamp, (c.throttle, c.steer, c.brake, c.reverse)))
    recorded = [(s, (c.throttle, c.steer, c.brake, c.reverse)) for s, c in sorted(cmds.items())]
    return recorded, out


def _first_difference(a, b, tol=1e-5):
    for i, ((s, x), (_, y)) in enumerate(zip(a, b)):
        if any(abs(float(p) - float(q)) > tol for p, q in zip(x, y)):
            return i, s
    return None


def test_a_changed_parameter_diverges_where_an_independent_rerun_says(demo_mcap, tmp_path):
    recorded, base = _independent_commands(demo_mcap, COConfig())
    assert _first_difference(recorded, base) is None  # the naive re-run agrees with the recording
    _, changed = _independent_commands(demo_mcap, apply_overrides(COConfig(), [REV_SPEED]))
    expect = _first_difference(base, changed)
    assert expect is not None and expect[0] > 20  # the reverse segment, well into the run
    out = tmp_path / "diff.json"
    assert resim_main([str(demo_mcap), "--set", REV_SPEED, "--out", str(out), "--no-progress"]) == 1
    d = json.loads(out.read_text())["first_divergence"]
    assert (d["frame"], d["stamp_ns"]) == expect
    assert d["topic"] == "/twin/control/cmd" and d["field"] in ("throttle", "steer", "brake", "reverse")
    i = expect[0]
    k = ("throttle", "steer", "brake", "reverse").index(d["field"])
    assert math.isclose(d["expected"], recorded[i][1][k], abs_tol=1e-6)
    assert math.isclose(d["actual"], changed[i][1][k], abs_tol=1e-6)
    assert d["t_s"] == pytest.approx((d["stamp_ns"] - recorded[0][0]) / 1e9)
    assert "ego" in d and "seg" in d["recorded_detail"]


def test_library_api_stop_at_first_and_frame_inputs(demo_mcap):
    rec = open_recording(demo_mcap)
    frames = list(recorded_frames(rec, ResimConfig()))
    # (a frame the live node had no task for yet, under load, is given none: the next test)
    assert all(f.exact and f.boxes_msg is not None and (f.task_msg is not None or f.recorded_detail == NO_TASK)
               for f in frames)
    assert [f.index for f in frames] == list(range(len(frames)))
    policy = COPolicy(apply_overrides(COConfig(), [REV_SPEED]))
    res = resim(rec, policy, ResimConfig(stop_at_first=True))
    assert res.diverged and res.divergent_frames == 1 and res.frames == res.first.frame + 1
    with pytest.raises(NothingToCompareError):
        list(recorded_frames(rec, ResimConfig(namespace="/car")))


def _as_if_the_first_frame_had_no_task(src, dst):
    """A copy of the recording in which the node answered its first frame without a task (as a
    loaded host does when the task's callback comes after the odometry's): the recorded status
    says NO_TASK and the command is the full brake; the task's log time is left before it."""
    rec = open_recording(src)
    first = min(msgs.stamp_ns(m.msg.header) for m in rec.decoded(topics=["/twin/control/cmd"]))
    with RecordingWriter(dst) as w:
        for m in rec.messages():
            info = rec.topics()[m.topic]
            data = m.data
            if m.topic == "/twin/control/cmd":
                msg = deserialize(data, m.typename)
                if msgs.stamp_ns(msg.header) == first:
                    data = serialize(msgs.vehicle_control(first, throttle=0.0, steer=0.0, brake=1.0, reverse=False,
                                                          hand_brake=False))
            elif m.topic == "/twin/icoil/status":
                msg = deserialize(data, m.typename)
                if int(msg.frame_stamp_ns) == first:
                    data = serialize(dataclasses.replace(msg, detail=NO_TASK))
            w.add(w.channel(m.topic, m.typename, schema_text=info.schema_text or None), data,
                  log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns, sequence=m.sequence)
    return first


def test_a_frame_the_node_had_no_task_for_is_replayed_without_one(demo_mcap, tmp_path):
    doctored = tmp_path / "no_task_first.mcap"
    first = _as_if_the_first_frame_had_no_task(demo_mcap, doctored)
    rec = open_recording(doctored)
    frames = list(recorded_frames(rec, ResimConfig()))
    assert frames[0].stamp_ns == first and frames[0].task_msg is None
    assert all(f.task_msg is not None for f in frames[1:4])  # the task is the next frame's
    res = resim(rec, COPolicy(), ResimConfig(stop_at_first=True))
    assert res.decisions[0].detail == NO_TASK and res.decisions[0].command.brake == 1.0
    # resim reproduced the brake; what the policy then does differs from the live run (which
    # did decide the first frame), so a divergence, if any, comes later
    assert res.first is None or res.first.frame > 0


def test_overrides_reject_unknown_keys_and_wrong_kinds():
    cfg = apply_overrides(COConfig(), ["mpc.d_safe_m=0.06", "tracking.fwd_speed_mps=1", "mpc.solver=ipopt",
                                       "replan_period_ns=5e8"])
    assert cfg.mpc.d_safe_m == 0.06 and cfg.tracking.fwd_speed_mps == 1.0 and cfg.mpc.solver == "ipopt"
    assert cfg.replan_period_ns == 500_000_000 and COConfig().mpc.d_safe_m != 0.06  # not mutated
    for bad, words in [("mpc.d_safe=0.1", "unknown setting 'mpc.d_safe'"), ("nope.x=1", "unknown setting 'nope'"),
                       ("mpc=1", "group of settings"), ("mpc.horizon=2.5", "not a int"),
                       ("mpc.d_safe_m.x=1", "not a group"), ("mpc.d_safe_m", "dotted.key=value"),
                       ("mpc.fallback_solver=1", "not a bool")]:
        with pytest.raises(OverrideError, match=words.replace("(", r"\(")):
            apply_overrides(COConfig(), [bad])


def test_cli_errors_exit_2(demo_mcap, tmp_path, capsys):
    assert resim_main([str(demo_mcap), "--set", "mpc.nope=1", "--no-progress"]) == 2
    assert "unknown setting 'mpc.nope'" in capsys.readouterr().err
    assert resim_main([str(tmp_path / "missing.mcap"), "--no-progress"]) == 2
    assert resim_main([str(demo_mcap), "--ns", "/car", "--no-progress"]) == 2


def test_resim_builds_the_icoil_policy_the_recording_was_driven_with():
    """`icoil resim --mode icoil --no-shield` re-runs a `icoil drive --no-shield` recording with
    the same controller (the IL safety check off); the demo test resims the default (check on)."""
    from replay.cli import _make_policy

    policy = _make_policy("icoil", [], None, shield=False)
    assert policy.shield is None
    with pytest.raises(SystemExit, match="no-such.toml"):
        _make_policy("icoil", [], None, hsa_config="/nonexistent/no-such.toml")
