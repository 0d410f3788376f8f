"""The IL node: a rendered BEV in, a command and the probability vector out; start-up errors."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from keyspace import msgs, topics
from keyspace.node import Node
from icoil.controller_node import ControllerNode, ControllerNodeConfig, Frame
from icoil.hsa import entropy
from icoil.il.collect import _rig
from icoil.il.errors import IncompatibleModelError, ModelNotFoundError
from icoil.il.node import MODE_IL, MODE_STOP, ILControllerPolicy
from icoil.perception.bev import BevTransformer
from ..helpers import parking_task_msg, tiny_il_checkpoint


@pytest.fixture(scope="module")
def rendered_bev():
    """A 160 x 160 BEV of the twin, made as `icoil perceive` makes it."""
    from twin.scenarios import make_scenario
    from twin.sim import TwinSim

    with TwinSim() as sim:
        sim.reset(make_scenario("normal", 5, start="close"))
        frames = sim.render()
    return BevTransformer(_rig(frames)).transform({n: f.rgb for n, f in frames.items()})


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return tiny_il_checkpoint(tmp_path_factory.mktemp("il") / "m.pt")


def _frame(bev_msg, stamp=50_000_000):
    return Frame(stamp_ns=stamp, ego=(0.0, 0.0, 0.0, 0.0, None), boxes=[], task=None, bev=bev_msg)


def test_policy_decides_on_a_rendered_bev(rendered_bev, model_path):
    assert rendered_bev.shape == (160, 160, 3) and rendered_bev.std() > 10
    pol = ILControllerPolicy(model_path)
    d = pol.decide(_frame(msgs.image(rendered_bev, 50_000_000, "twin/base_link", "rgb8")))
    p = pol.last_probabilities
    assert d.mode == MODE_IL and p.shape == (11,) and p.min() >= 0 and abs(p.sum() - 1) < 1e-9
    a = int(np.argmax(p))
    want = pol.il.action_table.decode(a)
    c = d.command
    assert (c.throttle, c.steer, c.brake, c.reverse) == (want.throttle, want.steer, want.brake, want.reverse)
    assert d.extra["action"] == a and d.entropy == pytest.approx(entropy(p)) and d.il_time_s > 0
    d_bgr = pol.decide(_frame(msgs.image(rendered_bev[..., ::-1], 50_000_000, "twin/base_link", "bgr8")))
    assert np.array_equal(pol.last_probabilities, p) and d_bgr.command == c


def test_no_or_bad_bev_brakes(model_path):
    pol = ILControllerPolicy(model_path)
    d = pol.decide(_frame(None))
    assert d.mode == MODE_STOP and d.command.brake == 1.0 and pol.no_bev == 1
    mono = msgs.image(np.zeros((160, 160), np.uint8), 1, "x", "mono8")
    d = pol.decide(_frame(mono))
    assert d.mode == MODE_STOP and d.command.brake == 1.0 and pol.bad_bev == 1


def test_missing_and_incompatible_models_fail_at_start_up(tmp_path, model_path):
    with pytest.raises(ModelNotFoundError):
        ILControllerPolicy(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(IncompatibleModelError):
        ILControllerPolicy(junk)
    for path, text in ((tmp_path / "missing.pt", "no IL model"), (junk, "not a readable torch checkpoint")):
        r = subprocess.run([sys.executable, "-m", "keyspace.cli_main", "drive", "--mode", "il", "--model", str(path)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and text in r.stderr, r.stderr


def test_il_node_on_the_key_space_publishes_command_and_probabilities(zenoh_config, rendered_bev, model_path):
    ns = "/twin"
    pol = ILControllerPolicy(model_path)
    with Node("feeder", ns, config=zenoh_config) as fn, Node("il", ns, config=zenoh_config) as cn:
        pol.attach(cn, ns)
        ctl = ControllerNode(cn, pol, ControllerNodeConfig(namespace=ns, inputs_wait_s=1.0))
        cmds = fn.create_subscription(topics.CONTROL_CMD.resolve(ns), topics.CONTROL_CMD.typename)
        probs = fn.create_subscription(topics.IL_PROBABILITIES.resolve(ns), topics.IL_PROBABILITIES.typename)
        pubs = {s: fn.create_publisher(s.resolve(ns), s.typename)
                for s in (topics.PARKING_TASK, topics.GT_DETECTIONS, topics.BEV_IMAGE, topics.ODOM)}
        worker = threading.Thread(target=ctl.run, daemon=True)
        worker.start()
        time.sleep(0.5)
        pubs[topics.PARKING_TASK].publish(parking_task_msg())
        time.sleep(0.2)
        got_cmd = got_p = None
        for i in range(3):
            stamp = (i + 1) * 50_000_000
            pubs[topics.GT_DETECTIONS].publish(msgs.detection_array(stamp, "twin/odom", []))
            pubs[topics.BEV_IMAGE].publish(msgs.image(rendered_bev, stamp, "twin/base_link"))
            before_c, before_p = cmds.received, probs.received
            pubs[topics.ODOM].publish(msgs.odometry(stamp, -1.2, 0.9, 0.0, 0.0, 0.0))
            got_cmd, got_p = cmds.wait(5.0, after=before_c), probs.wait(5.0, after=before_p)
            assert got_cmd is not None and got_p is not None, f"frame {i}: no output"
        ctl.stop()
        worker.join(5)
    p = np.asarray(got_p[0].data, dtype=np.float64)
    assert p.shape == (11,) and abs(p.sum() - 1) < 1e-5
    assert got_p[0].layout.dim[0].label == "action" and got_p[1].source_time_ns == 150_000_000
    assert msgs.stamp_ns(got_cmd[0].header) == 150_000_000 and ctl.errors == 0
    want = pol.il.action_table.decode(int(np.argmax(p)))
    assert got_cmd[0].reverse == want.reverse and got_cmd[0].steer == pytest.approx(want.steer)


def test_the_shipped_model_loads_and_gives_a_distribution(rendered_bev):
    from icoil.il.model import default_model_path, load_checkpoint

    path = default_model_path()
    assert path.is_file() and path.stat().st_size < 3_000_000
    ckpt = load_checkpoint()
    assert ckpt.config.input.hwc == (64, 64, 3) and ckpt.action_table.num_classes == 11
    assert ckpt.metadata["val_accuracy"] > 0.5
    # it carries its dataset card and how it was trained
    card = ckpt.metadata["dataset_card"]
    assert card["num_samples"] > 10_000 and card["episodes"] > 100 and ckpt.metadata["epochs_run"] >= 1
    pol = ILControllerPolicy()
    from icoil.inputs import parking_task

    frame = _frame(msgs.image(rendered_bev, 1, "twin/base_link"))
    frame.task = parking_task(parking_task_msg())
    d = pol.decide(frame)
    assert d.mode == MODE_IL
    p = pol.last_probabilities
    assert p.shape == (11,) and np.all(p >= 0) and abs(p.sum() - 1) < 1e-9 and 0 <= entropy(p) <= math.log(11)


def test_a_state_model_is_given_the_goal_speed_and_the_gear_sent(rendered_bev, tmp_path):
    from icoil.co.lowlevel import BRAKE, Command
    from icoil.il.state import il_state
    from icoil.inputs import parking_task
    from ..helpers import tiny_il_checkpoint

    pol = ILControllerPolicy(tiny_il_checkpoint(tmp_path / "s.pt", state=True))
    assert pol.il.state_dim == 6
    task = parking_task(parking_task_msg())
    bev = msgs.image(rendered_bev, 1, "twin/base_link", "rgb8")
    frame = Frame(stamp_ns=1, ego=(-1.2, 0.9, 0.1, 0.2, None), boxes=[], task=task, bev=bev)
    want = il_state(-1.2, 0.9, 0.1, 0.2, task.goal.x, task.goal.y, task.goal.yaw, 1)
    assert np.array_equal(pol.state_of(frame), want)
    d_fwd = pol.decide(frame)
    assert d_fwd.mode == MODE_IL
    p_fwd = pol.last_probabilities.copy()
    # a reverse command went out (whoever decided it): the next frame's state says reverse,
    # a brake after it keeps the gear, a reset forgets it
    pol.command_sent(1, Command(throttle=0.3, steer=0.0, brake=0.0, reverse=True), 0)
    pol.command_sent(2, BRAKE, 0)
    assert pol.state_of(frame)[5] == -1
    pol.decide(frame)
    assert not np.allclose(pol.last_probabilities, p_fwd)  # the network sees the gear
    pol.reset()
    assert pol.state_of(frame)[5] == 1
    # no task, or a NaN pose: no state, so the car brakes and the frame is counted
    for bad in (Frame(stamp_ns=2, ego=(0.0, 0.0, 0.0, 0.0, None), boxes=[], task=None, bev=bev),
                Frame(stamp_ns=3, ego=(float("nan"), 0.0, 0.0, 0.0, None), boxes=[], task=task, bev=bev)):
        d = pol.decide(bad)
        assert d.mode == MODE_STOP and d.command.brake == 1.0
    assert pol.counters()["il_bad_state_frames"] == 2


def test_icoil_tells_il_the_gear_of_what_was_sent(tmp_path):
    from icoil.co.lowlevel import Command
    from icoil.icoil_policy import ICOILPolicy
    from ..helpers import tiny_il_checkpoint

    pol = ICOILPolicy(tiny_il_checkpoint(tmp_path / "s.pt", state=True))
    pol.command_sent(5, Command(throttle=0.2, steer=0.1, brake=0.0, reverse=True), 0)
    assert pol.il.gear.gear == -1 and "il_bad_state_frames" in pol.counters()
