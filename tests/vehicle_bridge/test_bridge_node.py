"""The bridge on the key space over a virtual bus with the ECU emulator: commands to frames,
feedback to odometry/status/diagnostics, enable policy, liveliness, a killed controller."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from keyspace import msgs, topics, types
from keyspace.node import Node
from vehicle_bridge import BridgeConfig, BusConfig, EcuCore, EcuRunner, GateConfig, KinematicPlant
from vehicle_bridge.node import BridgeNode, BridgeNodeConfig, TappedBridgeCore
from vehicle_bridge.runner import BridgeRunner
from vehicle_bridge.safety import GateState, StopReason
from keyspace.topics import INITIAL_POSE

NS = "/car"
ROOT = Path(__file__).resolve().parents[2]


class Rig:
    """Bridge + ECU (kinematic plant) on one virtual channel, the bridge on the key space, and
    a spinner thread publishing its outputs."""

    def __init__(self, zenoh_config, channel, *, gate: GateConfig | None = None, **node_kw):
        bus = BusConfig(interface="virtual", channel=channel)
        self.ecu = EcuRunner(bus, EcuCore(KinematicPlant())).start()
        self.core = TappedBridgeCore(BridgeConfig(gate=gate or GateConfig()))
        self.runner = BridgeRunner(bus, core=self.core).start()
        self.node = Node("vehicle_bridge", NS, config=zenoh_config)
        self.bridge = BridgeNode(self.runner, self.node, BridgeNodeConfig(namespace=NS, **node_kw))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.bridge.run, args=(self._stop.is_set,), daemon=True)
        self._thread.start()

    def wait_healthy(self, timeout_s=2.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.runner.vehicle_state().valid:
                return True
            time.sleep(0.02)
        return False

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.bridge.close()
        self.node.close()
        self.runner.stop()
        self.ecu.stop()


@pytest.fixture
def rig_factory(zenoh_config, channel):
    rigs = []

    def make(**kw):
        rigs.append(Rig(zenoh_config, channel, **kw))
        return rigs[-1]
    yield make
    for r in rigs:
        r.close()


def wait_until(pred, timeout_s=3.0, period_s=0.01):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period_s)
    return pred()


def test_commands_drive_the_car_and_feedback_reaches_the_key_space(rig_factory, zenoh_config):
    rig = rig_factory()
    assert rig.wait_healthy()
    with Node("ctl", NS, config=zenoh_config) as ctl:
        odom = ctl.create_subscription(topics.ODOM.resolve(NS), topics.ODOM.typename)
        status = ctl.create_subscription(topics.VEHICLE_STATUS.resolve(NS), topics.VEHICLE_STATUS.typename)
        diag = ctl.create_subscription(topics.DIAGNOSTICS.resolve(NS), topics.DIAGNOSTICS.typename)
        enable = ctl.create_publisher(topics.CONTROL_ENABLE.resolve(NS), topics.CONTROL_ENABLE.typename)
        cmd = ctl.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
        time.sleep(0.3)
        cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.5))
        enable.publish(msgs.T("std_msgs/msg/Bool")(data=True))
        assert wait_until(lambda: rig.core.gate.state == GateState.ENABLED)
        for _ in range(50):  # 1 s at 50 Hz, turning left (CARLA steer < 0)
            cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.5, steer=-0.5))
            time.sleep(0.02)
        got = odom.latest()
        assert got is not None
        m, _ = got
        assert m.header.frame_id == "car/odom" and m.child_frame_id == "car/base_link"
        x, y, yaw, v, w = msgs.odometry_state(m)
        true = rig.ecu.plant_state()
        assert x > 0.1 and y > 0.0 and yaw > 0.0 and v > 0.2 and w > 0.0
        assert math.hypot(x - true.x_m, y - true.y_m) < 0.05
        st, _ = status.latest()
        assert st.enabled and not st.manual_mode and st.speed_mps > 0.2 and st.steering_angle_rad > 0
        assert st.battery_voltage_v > 6.0
        assert diag.wait(2.0) is not None
        keys = {kv.key for kv in diag.latest()[0].status[0].values}
        for k in ("gate_state", "stale", "nan_rejected", "bad_checksum", "counter_jumps", "bus_tx_frames",
                  "bus_tx_enobufs", "bus_bus_off", "loop_errors", "liveliness_stops", "controller_publishers"):
            assert k in keys, k


def test_killing_the_controller_process_stops_the_car_within_100ms(rig_factory, peer_env, channel):
    rig = rig_factory(auto_enable=True)
    assert rig.wait_healthy()
    last_cmd = []
    orig = rig.bridge._on_command

    def spy(msg, info):
        orig(msg, info)
        last_cmd.append(time.monotonic_ns())
    rig.bridge.s_cmd.callback = spy
    env = dict(peer_env, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "tests.vehicle_bridge.cmd_peer", NS, "0.6"], env=env,
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    listener = None
    try:
        assert wait_until(lambda: rig.core.gate.state == GateState.ENABLED, 15), proc.stderr.read1(4096)
        assert wait_until(lambda: rig.ecu.plant_state().speed_mps > 0.2, 3)
        assert rig.bridge.watch.count == 1
        listener = can.Bus(interface="virtual", channel=channel)  # sees frames from now on
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        drive_id = rig.core.codec.frame_id("DRIVE_CMD")
        stop_ns = None
        end = time.monotonic() + 2
        while stop_ns is None and time.monotonic() < end:
            msg = listener.recv(0.5)
            if msg is not None and msg.arbitration_id == drive_id:
                sig = rig.core.codec.decode(drive_id, bytes(msg.data)).signals
                if sig["ENABLE"] < 0.5 and sig["BRAKE"] > 0.99:
                    stop_ns = time.monotonic_ns()
        assert stop_ns is not None, "no stop frame after the controller died"
        gap_ms = (stop_ns - last_cmd[-1]) / 1e6
        assert gap_ms < 100, gap_ms
        assert rig.core.gate.state == GateState.STOPPED
        assert rig.core.gate.reason in (StopReason.STALE_COMMAND, StopReason.LIVELINESS_LOST)
        assert wait_until(lambda: rig.bridge.watch.count == 0, 5)  # the router dropped its tokens
        assert wait_until(lambda: abs(rig.ecu.plant_state().speed_mps) < 1e-6, 2)
        time.sleep(0.2)  # no controller: auto-enable never re-engages
        assert rig.core.gate.state == GateState.STOPPED
    finally:
        if listener is not None:
            listener.shutdown()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_losing_controller_liveliness_stops_even_with_fresh_commands_timeout(rig_factory, zenoh_config):
    """With a long command timeout, only the liveliness token tells the bridge the controller left."""
    rig = rig_factory(gate=GateConfig(cmd_timeout_s=5.0), auto_enable=True)
    assert rig.wait_healthy()
    ctl = Node("ctl", NS, config=zenoh_config)
    try:
        cmd = ctl.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
        assert wait_until(lambda: rig.bridge.watch.count == 1)
        cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.3))
        assert wait_until(lambda: rig.core.gate.state == GateState.ENABLED)
    finally:
        ctl.close()
    assert wait_until(lambda: rig.core.gate.state == GateState.STOPPED, 2)
    assert rig.core.gate.reason == StopReason.LIVELINESS_LOST
    assert rig.bridge.diagnostics()["liveliness_stops"] == 1


def test_auto_enable_respects_an_operator_disable_and_wildcard_keys_are_rejected(rig_factory, zenoh_config):
    rig = rig_factory(auto_enable=True)
    assert rig.wait_healthy()
    with Node("ctl", NS, config=zenoh_config) as ctl:
        cmd = ctl.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
        enable = ctl.create_publisher(topics.CONTROL_ENABLE.resolve(NS), topics.CONTROL_ENABLE.typename)
        assert wait_until(lambda: rig.bridge.watch.count == 1)
        cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.3))
        assert wait_until(lambda: rig.core.gate.state == GateState.ENABLED)
        enable.publish(msgs.T("std_msgs/msg/Bool")(data=False))
        assert wait_until(lambda: rig.core.gate.state == GateState.DISABLED)
        for _ in range(5):
            cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=0.3))
            time.sleep(0.02)
        assert rig.core.gate.state == GateState.DISABLED  # the operator's disable holds
        payload = types.serialize(msgs.vehicle_control(time.time_ns(), throttle=1.0))
        ctl.session.put("0/car/**", payload)
        assert wait_until(lambda: rig.bridge.counters["cmd_wildcard_rejected"] >= 1, 2)


def test_raw_frames_and_initial_pose(rig_factory, zenoh_config):
    rig = rig_factory(publish_frames=True)
    assert rig.wait_healthy()
    with Node("ctl", NS, config=zenoh_config) as ctl:
        rx = ctl.create_subscription(topics.CAN_RX.resolve(NS), topics.CAN_RX.typename)
        tx = ctl.create_subscription(topics.CAN_TX.resolve(NS), topics.CAN_TX.typename)
        odom = ctl.create_subscription(topics.ODOM.resolve(NS), topics.ODOM.typename)
        pose = ctl.create_publisher(INITIAL_POSE.resolve(NS), INITIAL_POSE.typename)
        assert rx.wait(2.0) is not None and tx.wait(2.0) is not None
        ids = {rig.core.codec.frame_id(n) for n in ("VEHICLE_STATUS", "WHEEL_ODOM", "BATTERY", "FAULTS")}
        assert rx.latest()[0].id in ids and tx.latest()[0].id in {0x100, 0x101}
        assert rx.latest()[0].dlc == 8
        P = msgs.T("geometry_msgs/msg/PoseWithCovarianceStamped")
        import numpy as np
        time.sleep(0.2)
        pose.publish(P(header=msgs.header(time.time_ns(), "car/odom"), pose=msgs.T(
            "geometry_msgs/msg/PoseWithCovariance")(pose=msgs.pose(-1.5, 0.9, 0.2), covariance=np.zeros(36))))
        assert wait_until(lambda: odom.latest() is not None
                          and abs(msgs.odometry_state(odom.latest()[0])[0] + 1.5) < 1e-6, 2)
        x, y, yaw, _, _ = msgs.odometry_state(odom.latest()[0])
        assert (y, yaw) == pytest.approx((0.9, 0.2))
