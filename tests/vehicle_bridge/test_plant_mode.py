"""The twin as the ECU's plant: controller -> Zenoh -> bridge -> CAN (virtual) -> ECU ->
plant/actuation -> twin -> plant/state -> ECU -> CAN -> bridge -> odom -> controller."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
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


@pytest.mark.parametrize("yaw_source", ["steer", "gyro"])
def test_twin_plant_closed_loop_over_can(zenoh_config, channel, yaw_source):
    """Bridge odometry follows the twin's car with either yaw source: the steering model, or
    the gyro (the twin's true yaw rate, plant/imu -> ECU -> WHEEL_ODOM.YAW_RATE). Both end
    about 1 cm off over this 2.5 s turn; docs/can.md "Odometry" has a longer drive."""
    config = TwinConfig().override("judge", timeout_s=2.5)
    bus = BusConfig(interface="virtual", channel=channel)
    with Node("twin", NS, config=zenoh_config) as tn, Node("ecu", NS, config=zenoh_config) as en, \
            Node("vehicle_bridge", NS, config=zenoh_config) as bn, Node("ctl", NS, config=zenoh_config) as cn, \
            TwinSim(config) as sim:
        twin = PlantTwinNode(sim, tn, TwinNodeConfig(namespace=NS, cameras=False))
        plant = KeyspacePlant(en, NS)
        ecu = EcuRunner(bus, EcuCore(plant)).start()
        runner = BridgeRunner(bus, BridgeConfig(yaw_source=yaw_source)).start()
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
        assert plant.imu_samples > 20  # the twin's gyro reached the ECU
        assert twin.actuations > 20 and record.invalid_commands == 0


def _imu(z: float):
    not_given = np.array([-1.0] + [0.0] * 8)
    return msgs.T("sensor_msgs/msg/Imu")(
        header=msgs.header(time.time_ns(), "car/base_link"), orientation=msgs.quaternion_from_yaw(0.0),
        orientation_covariance=not_given, angular_velocity=msgs.vector3(0.0, 0.0, z),
        angular_velocity_covariance=np.zeros(9), linear_acceleration=msgs.vector3(),
        linear_acceleration_covariance=not_given)


def test_the_ecu_reports_the_twins_gyro_and_falls_back_to_the_bicycle(zenoh_config):
    """WHEEL_ODOM.YAW_RATE = the twin's plant/imu yaw rate while fresh; the bicycle's
    v tan(delta) / L without it; a non-finite sample is ignored."""
    with Node("ecu", NS, config=zenoh_config) as en, Node("twin", NS, config=zenoh_config) as tn:
        plant = KeyspacePlant(en, NS, stale_after_s=0.5)
        VS = msgs.T("icoil_msgs/msg/VehicleStatus")
        state = tn.create_publisher(topics.PLANT_STATE.resolve(NS), topics.PLANT_STATE.typename)
        imu = tn.create_publisher(twin_plant.PLANT_IMU.resolve(NS), twin_plant.PLANT_IMU.typename)
        time.sleep(0.3)
        state.publish(VS(header=msgs.header(time.time_ns(), ""), speed_mps=0.5, steering_angle_rad=0.3, gear=0,
                         enabled=True, manual_mode=False, estop=False, faults=0, battery_voltage_v=7.4))
        deadline = time.monotonic() + 3
        while not plant.has_state and time.monotonic() < deadline:
            time.sleep(0.02)
        bicycle = 0.5 * math.tan(0.3) / 0.325
        assert plant.state().yaw_rate_radps == pytest.approx(bicycle, rel=1e-6)
        imu.publish(_imu(0.42))
        while plant.imu_samples < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        imu.publish(_imu(float("nan")))  # after the good one: the ECU takes the newest sample only
        time.sleep(0.1)
        st = plant.state()
        assert plant.imu_samples == 1 and st.yaw_rate_radps == pytest.approx(0.42)
        assert st.wheel_speed_rr_mps - st.wheel_speed_rl_mps == pytest.approx(0.20 * 0.42)
        time.sleep(0.6)   # the gyro goes stale: back to the bicycle
        assert plant.state().yaw_rate_radps == pytest.approx(bicycle, rel=1e-6)
