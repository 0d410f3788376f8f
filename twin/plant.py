"""The twin's plant mode (``icoil twin --plant --ns /car``): the twin's car is the plant of an
ECU emulator, for hardware-in-the-loop runs.

* The car obeys ``<ns>/plant/actuation`` (ackermann_msgs/AckermannDriveStamped from
  ``icoil ecu --plant twin``), not the controller's ``<ns>/control/cmd``.
* It reports its true state on ``<ns>/plant/state`` (icoil_msgs/VehicleStatus: measured
  speed along the heading, the steering servo's angle, the gear) every frame, and just before
  it its true yaw rate on ``<ns>/plant/imu`` (sensor_msgs/Imu, angular_velocity.z, rad/s CCW;
  no orientation nor acceleration: covariance[0] = -1), the car's gyro.
* It still publishes the cameras, ground truth, /tf_static, vehicle and episode status and the
  parking task under the car's namespace (not ``<ns>/vehicle/status``: the bridge
  publishes it from CAN), and judges the episode as in sim mode; it does NOT
  publish ``<ns>/odom`` nor the odom -> base_link /tf: the bridge makes both from CAN feedback.
* During the first ``initial_pose_s`` of an episode it publishes the car's pose on
  ``<ns>/initialpose`` (geometry_msgs/PoseWithCovarianceStamped) so the bridge's wheel
  odometry starts in the lot's frame, as an operator's pose estimate would on the real car.
* Real time only (HIL is real time).

How actuation drives the car: the target (speed, acceleration bound, steering angle, gear in
the sign of ``jerk``) is converted back to the DriveCommand the shared powertrain model takes
(``drive_to_command``) and the twin's own ``Powertrain`` applies every limit (acceleration,
brake, coast, servo rate, the gear rule), so sim and HIL share one model of the car. A speed
target != 0 is throttle |v| / max_speed in that gear; a zero target is a brake of
acceleration / brake_decel, or a coast when the bound is the coast-down rate. The twin's
0.5 s command watchdog brakes the car when actuation stops (the ECU republishes every 50 ms).
"""

from __future__ import annotations

import logging
import math
import time

from keyspace import msgs, topics
from keyspace.node import MessageInfo, Node

from twin.node import TwinNode, TwinNodeConfig
from twin.sim import TwinSim

log = logging.getLogger(__name__)

PLANT_ACTUATION, PLANT_STATE, PLANT_IMU = topics.PLANT_ACTUATION, topics.PLANT_STATE, topics.PLANT_IMU
INITIAL_POSE = topics.INITIAL_POSE


def drive_to_command(speed_mps: float, accel_mps2: float, steer_rad: float, reverse: bool, *,
                     max_speed_mps: float = 1.0, max_steer_rad: float = 0.5, brake_decel_mps2: float = 3.0,
                     coast_decel_mps2: float = 0.5) -> dict:
    """Ackermann target -> the powertrain's command fields (throttle, steer, brake, reverse),
    CARLA convention (steer > 0 right). Raises ValueError for non-finite input."""
    if not all(math.isfinite(v) for v in (speed_mps, accel_mps2, steer_rad)):
        raise ValueError(f"non-finite actuation ({speed_mps}, {accel_mps2}, {steer_rad})")
    steer = max(-1.0, min(1.0, -steer_rad / max_steer_rad))
    if speed_mps != 0.0:
        return {"throttle": min(1.0, abs(speed_mps) / max_speed_mps), "steer": steer, "brake": 0.0,
                "reverse": speed_mps < 0.0}
    brake = 0.0 if accel_mps2 <= coast_decel_mps2 + 1e-6 else min(1.0, abs(accel_mps2) / brake_decel_mps2)
    return {"throttle": 0.0, "steer": steer, "brake": brake, "reverse": reverse}


class PlantTwinNode(TwinNode):
    """TwinNode whose car is driven by the ECU's actuation; see the module docstring."""

    def __init__(self, sim: TwinSim, node: Node, config: TwinNodeConfig | None = None, *,
                 initial_pose_s: float = 1.0) -> None:
        config = config or TwinNodeConfig(namespace=topics.CAR_NS)
        if config.lockstep:
            raise ValueError("plant mode runs in real time; lockstep is not supported")
        super().__init__(sim, node, config)
        ns = config.namespace
        node.destroy(self.s_cmd)   # the controller's commands go to the bridge, not to the car
        node.destroy(self.p_odom)  # the bridge makes odometry and vehicle status from CAN
        node.destroy(self.p_vehicle)
        self.p_odom = self.p_vehicle = None
        self.s_cmd = node.create_subscription(PLANT_ACTUATION.resolve(ns), PLANT_ACTUATION.typename,
                                              self._on_actuation)
        self.p_state = node.create_publisher(PLANT_STATE.resolve(ns), PLANT_STATE.typename)
        self.p_imu = node.create_publisher(PLANT_IMU.resolve(ns), PLANT_IMU.typename)
        self.p_pose = node.create_publisher(INITIAL_POSE.resolve(ns), INITIAL_POSE.typename)
        self._pose_frames = max(1, round(initial_pose_s * sim.config.physics.control_hz))
        self.actuations = 0

    def _on_actuation(self, msg, info: MessageInfo) -> None:
        d, v = msg.drive, self.sim.config.vehicle
        try:
            fields = drive_to_command(d.speed, d.acceleration, d.steering_angle, d.jerk < 0,
                                      max_speed_mps=v.max_speed_mps, max_steer_rad=v.max_steer_rad,
                                      brake_decel_mps2=v.brake_decel_mps2, coast_decel_mps2=v.coast_decel_mps2)
        except ValueError as exc:
            self.inbox.invalid += 1
            log.warning("actuation rejected: %s", exc)
            return
        self.actuations += 1
        self.inbox.on_message(msgs.vehicle_control(msgs.stamp_ns(msg.header), **fields), info)

    def publish_frame(self, status) -> None:
        """The plant state (and the initial pose), then the world; the ego's odometry, tf and
        vehicle status are the bridge's to publish from CAN feedback."""
        sim, now = self.sim, self.sim.sim_time_ns
        frame = sim.frame_index
        ego = sim.ego_state()
        self.p_imu.publish(self._imu(ego, now), now)   # before the state: the ECU sends on the state
        self.p_state.publish(self._plant_state(ego, now), now)
        if frame < self._pose_frames:
            P = msgs.T("geometry_msgs/msg/PoseWithCovarianceStamped")
            self.p_pose.publish(P(header=msgs.header(time.time_ns(), self.frame_id("odom")),
                                  pose=msgs.T("geometry_msgs/msg/PoseWithCovariance")(
                                      pose=msgs.pose(ego.x_m, ego.y_m, ego.yaw_rad),
                                      covariance=_zeros36())), now)
        self.publish_world(status)  # not publish_vehicle: odometry comes from the bridge

    def _plant_state(self, ego, now: int):
        VS = msgs.T("icoil_msgs/msg/VehicleStatus")
        return VS(header=msgs.header(now, self.frame_id("base_link")), speed_mps=ego.speed_mps,
                  steering_angle_rad=ego.steer_rad, gear=VS.GEAR_REVERSE if ego.gear < 0 else VS.GEAR_FORWARD,
                  enabled=True, manual_mode=False, estop=False, faults=0, battery_voltage_v=7.4)

    def _imu(self, ego, now: int):
        not_given = [-1.0] + [0.0] * 8
        return msgs.T("sensor_msgs/msg/Imu")(
            header=msgs.header(now, self.frame_id("base_link")), orientation=msgs.quaternion_from_yaw(0.0),
            orientation_covariance=_array(not_given), angular_velocity=msgs.vector3(0.0, 0.0, ego.yaw_rate_radps),
            angular_velocity_covariance=_array([0.0] * 9), linear_acceleration=msgs.vector3(),
            linear_acceleration_covariance=_array(not_given))


def _array(values):
    import numpy as np

    return np.asarray(values, dtype=np.float64)


def _zeros36():
    import numpy as np

    return np.zeros(36, dtype=np.float64)
