"""The twin as the ECU's plant: controller -> Zenoh -> bridge -> CAN (virtual) -> ECU ->
plant/actuation -> twin -> plant/state -> ECU -> CAN -> bridge -> odom -> controller."""

from __future__ import annotations

import math
import threading
import time

import pytest

from keyspace import msgs, topics
from keyspace.graph import GraphView
from keyspace.keys import EntityKind
from keyspace.node import Node
from twin import plant as twin_plant
from twin.config import TwinConfig
from twin.node import TwinNodeConfig
from twin.plant import PlantTwinNode, drive_to_command
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from vehicle_bridge import BridgeConfig, BusConfig, EcuCore, EcuRunner
from vehicle_bridge.ecu_safety import Actuation
from vehicle_bridge.node import BridgeNode, BridgeNodeConfig
from vehicle_bridge.runner import BridgeRunner
from vehicle_bridge.twin_plant import KeyspacePlant, actuation_to_drive

NS = "/car"


@pytest.mark.parametrize("act, expect", [
    (Actuation(0.6, 0.0, 0.2, False, False), dict(throttle=0.6, brake=0.0, reverse=False, steer=-0.4)),
    (Actuation(0.5, 0.0, -0.5, True, False), dict(throttle=0.5, brake=0.0, reverse=True, steer=1.0)),
    (Actuation(0.0, 0.4, 0.0, True, False), dict(throttle=0.0, brake=0.4, reverse=True, steer=0.0)),
    (Actuation(0.7, 1.0, 0.0, False, False), dict(throttle=0.0, brake=1.0, reverse=False, steer=0.0)),
    (Actuation(0.0, 0.0, 0.0, False, False), dict(throttle=0.0, brake=0.0, reverse=False, steer=0.0)),
    (Actuation(0.3, 0.0, 0.0, False, True), dict(throttle=0.0, brake=1.0, reverse=False, steer=0.0)),
])
def test_actuation_round_trips_to_the_powertrain_command(act, expect):
    """ECU actuation -> AckermannDrive -> the DriveCommand the twin's powertrain takes."""
    d = actuation_to_drive(act)
    got = drive_to_command(d.speed_mps, d.accel_mps2, d.steer_rad, d.reverse)
    assert got == pytest.approx(expect)


def test_drive_to_command_rejects_non_finite():
    with pytest.raises(ValueError):
        drive_to_command(float("nan"), 1.5, 0.0, False)


def test_twin_plant_closed_loop_over_can(zenoh_config, channel):
    config = TwinConfig().override("judge", timeout_s=2.5)
    bus = BusConfig(interface="virtual", channel=channel)
    with Node("twin", NS, config=zenoh_config) as tn, Node("ecu", NS, config=zenoh_config) as en, \
            Node("vehicle_bridge", NS, config=zenoh_config) as bn, Node("ctl", NS, config=zenoh_config) as cn, \
            TwinSim(config) as sim:
        twin = PlantTwinNode(sim, tn, TwinNodeConfig(namespace=NS, cameras=False))
        ecu = EcuRunner(bus, EcuCore(KeyspacePlant(en, NS))).start()
        runner = BridgeRunner(bus, BridgeConfig()).start()
        bridge = BridgeNode(runner, bn, BridgeNodeConfig(namespace=NS, auto_enable=True))
        stop = threading.Event()
        spin = threading.Thread(target=bridge.run, args=(stop.is_set,), daemon=True)
        cmd = cn.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
        odoms = []

        def on_odom(m, info):  # a controller: answer each odometry with a left turn, stamped
            odoms.append(msgs.odometry_state(m))
            cmd.publish(msgs.vehicle_control(msgs.stamp_ns(m.header), throttle=0.4, steer=-0.3))
        cn.create_subscription(topics.ODOM.resolve(NS), topics.ODOM.typename, on_odom)
        graph = GraphView(cn.session)
        try:
            spin.start()
            time.sleep(0.3)
            sc = make_scenario("easy", 1, config=config)
            truth = []
            record = twin.run_episode(sc, lambda st: truth.append(sim.ego_state()))
            odom_pubs = {e.node for e in graph.entities()
                         if e.kind == EntityKind.PUBLISHER and e.topic == "/car/odom"}
        finally:
            graph.close()
            stop.set()
            spin.join(2)
            bridge.close()
            runner.stop()
            ecu.stop()
        assert odom_pubs == {"vehicle_bridge"}  # the twin leaves odometry to the bridge
        assert record.outcome == "timeout" and bridge.counters["auto_enables"] >= 1
        end = truth[-1]
        moved = math.dist(sc.start_pose[:2], (end.x_m, end.y_m))
        assert moved > 0.3, moved
        assert end.yaw_rad > sc.start_pose[2] + 0.2  # it turned left, as commanded
        x, y, yaw, _, _ = odoms[-1]
        assert math.hypot(x - end.x_m, y - end.y_m) < 0.06, (x, y, end)
        assert abs(yaw - end.yaw_rad) < 0.05
        assert twin.actuations > 20 and record.invalid_commands == 0
