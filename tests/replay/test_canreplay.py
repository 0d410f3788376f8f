"""CAN replay: a bridge run over python-can's virtual bus (ECU emulator + bridge node with
--publish-frames), recorded; its can/rx frames fed to a fresh bridge core reproduce the
recorded odometry and vehicle status: exactly with the bus-time tap (replay.cantap), to the
receive jitter with the stock TappedBridgeCore."""

from __future__ import annotations

import dataclasses
import itertools
import threading
import time

import pytest

from keyspace import msgs, topics
from keyspace.node import Node
from keyspace.session import SessionConfig
from replay import open_recording
from replay.canreplay import CanReplayConfig, NoCanFramesError, replay_can
from replay.cantap import BusTimeTappedBridgeCore
from replay.cli import resim_main
from replay.record import Recorder, RecorderConfig
from vehicle_bridge import BridgeConfig, BusConfig, EcuCore, EcuRunner, KinematicPlant
from vehicle_bridge.node import BridgeNode, BridgeNodeConfig, TappedBridgeCore
from vehicle_bridge.runner import BridgeRunner

NS = "/car"
_channels = itertools.count()
STOCK_POSE_TOL_M = 3e-3  # stock tap: frames stamped at receive time, integrated on bus time


def _drive(ctl: Node, seconds: float) -> None:
    """A controller: 50 Hz commands, forward, then turning left, then braking."""
    cmd = ctl.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
    time.sleep(0.3)
    n = int(seconds * 50)
    for i in range(n):
        steer = 0.0 if i < n // 3 else -0.6
        brake = 1.0 if i > 0.85 * n else 0.0
        cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.0 if brake else 0.6, steer=steer,
                                         brake=brake))
        time.sleep(0.02)


@pytest.fixture(scope="module", params=["bus-time", "stock"])
def can_run(request, tmp_path_factory, router_endpoint):
    """(recording, drops, pose tolerance) of a 2.5 s bridge run on a private virtual channel."""
    cfg = SessionConfig(connect=(router_endpoint,))
    path = tmp_path_factory.mktemp("can") / "bridge.mcap"
    bus = BusConfig(interface="virtual", channel=f"vb-replay-{next(_channels)}")
    tap = BusTimeTappedBridgeCore if request.param == "bus-time" else TappedBridgeCore
    ecu = EcuRunner(bus, EcuCore(KinematicPlant())).start()
    runner = BridgeRunner(bus, core=tap(BridgeConfig())).start()
    stop = threading.Event()
    try:
        with Node("vehicle_bridge", NS, config=cfg) as bn, Node("rec", "/", config=cfg) as rn, \
                Node("ctl", NS, config=cfg) as ctl:
            bridge = BridgeNode(runner, bn, BridgeNodeConfig(namespace=NS, auto_enable=True, publish_frames=True))
            spin = threading.Thread(target=bridge.run, args=(stop.is_set,), daemon=True)
            with Recorder(rn.session, path, domain_id=rn.domain_id, config=RecorderConfig(topics=(NS,))) as rec:
                spin.start()
                _drive(ctl, 2.5)
                time.sleep(0.2)
                stop.set()
                spin.join(2)
                time.sleep(0.3)
            bridge.close()
            drops = rec.total_drops()
    finally:
        stop.set()
        runner.stop()
        ecu.stop()
    return path, drops, (None if request.param == "bus-time" else STOCK_POSE_TOL_M)


def test_replayed_can_frames_reproduce_odometry_and_status(can_run):
    path, drops, pose_tol = can_run
    assert drops == 0
    rec = open_recording(path)
    t = rec.topics()
    assert t["/car/can/rx"].count > 300 and t["/car/odom"].count > 80
    res = replay_can(rec, CanReplayConfig(namespace=NS, pose_tol_m=pose_tol))
    assert res.first is None, res.summary()
    assert res.compared["/car/odom"] == t["/car/odom"].count
    assert res.compared["/car/vehicle/status"] == t["/car/vehicle/status"].count
    assert res.mismatches == {}
    assert res.diagnostics["bad_checksum"] == 0 and res.diagnostics["rx_frames"] == res.rx_frames
    # the run really moved and turned: the replay reproduced something non-trivial
    x, y, yaw, v, _ = msgs.odometry_state(list(rec.decoded(topics=["/car/odom"]))[-1].msg)
    assert x > 0.3 and y > 0.02 and yaw > 0.1
    if pose_tol is None:
        assert res.max_pose_error_m < 1e-9
    else:  # without the pose tolerance only the integrated pose may differ
        strict = replay_can(rec, CanReplayConfig(namespace=NS))
        assert set(strict.mismatches) <= {"/car/odom"}
        assert strict.first is None or strict.first.field.startswith("pose.pose.")


def test_a_changed_bridge_parameter_is_found_by_the_replay(can_run):
    path, _, pose_tol = can_run
    # a 10 % longer wheelbase: a smaller yaw rate (v tan(delta) / L) once the car turns
    longer = BridgeConfig(wheelbase_m=0.325 * 1.1)
    res = replay_can(open_recording(path), CanReplayConfig(namespace=NS, bridge=longer, pose_tol_m=pose_tol))
    assert res.first is not None and res.first.topic == "/car/odom", res.summary()
    assert res.first.field in ("twist.twist.angular.z", "pose.pose.orientation.z", "pose.pose.orientation.w",
                               "pose.pose.position.x", "pose.pose.position.y")
    assert abs(res.first.actual) < abs(res.first.expected) or res.first.field.startswith("pose")
    assert res.mismatches.get("/car/vehicle/status", 0) == 0  # the status does not depend on it


def test_resim_can_cli_and_a_recording_without_frames(can_run, tmp_path, capsys):
    path, _, pose_tol = can_run
    out = tmp_path / "can.json"
    tol = [] if pose_tol is None else ["--pose-tol", str(pose_tol)]
    assert resim_main([str(path), "--can", "--out", str(out), *tol]) == 0
    assert "reproduced" in capsys.readouterr().out
    assert out.stat().st_size > 0
    with pytest.raises(NoCanFramesError):
        replay_can(open_recording(path), dataclasses.replace(CanReplayConfig(), namespace="/other"))
    assert resim_main([str(path), "--can", "--ns", "/other"]) == 2
