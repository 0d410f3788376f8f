"""The topic contract: every topic the system uses, its type, rate, producer and consumers.

Topics live under a vehicle namespace (``/twin`` for the twin, ``/car`` for the real car,
or any ``--ns``); a handful are global (``/clock``, ``/tf``, ``/diagnostics``), as in ROS 2.
The same controller drives either vehicle because both publish the same names.
docs/keyspace.md renders this table; tests check the two agree.
"""

from __future__ import annotations

from dataclasses import dataclass

from .keys import DEFAULT_QOS, SENSOR_QOS, QosProfile, join, validate_namespace

TWIN_NS = "/twin"
CAR_NS = "/car"


@dataclass(frozen=True, kw_only=True)
class TopicSpec:
    """One row of the contract. ``name`` is relative to the vehicle namespace unless it
    starts with ``/``; ``{camera}`` is filled with a camera name."""

    name: str
    typename: str
    rate: str
    producer: str
    consumers: str
    qos: QosProfile = DEFAULT_QOS
    description: str = ""

    def resolve(self, namespace: str = TWIN_NS, camera: str | None = None, object_id: str | None = None) -> str:
        name = self.name
        for key, value in (("{camera}", camera), ("{object}", object_id)):
            if key in name:
                if value is None:
                    raise ValueError(f"topic {self.name} needs a value for {key}")
                name = name.replace(key, value)
        return join(validate_namespace(namespace), name)


CAMERA_IMAGE = TopicSpec(
    name="camera/{camera}/image_raw", typename="sensor_msgs/msg/Image", rate="per frame (20 Hz)",
    producer="twin (or the car's camera driver)", consumers="perception, recorder", qos=SENSOR_QOS,
    description="RGB image of one surround camera (front, rear, left, right)")
CAMERA_INFO = TopicSpec(
    name="camera/{camera}/camera_info", typename="sensor_msgs/msg/CameraInfo", rate="per frame",
    producer="twin / camera driver", consumers="perception", qos=SENSOR_QOS,
    description="intrinsics (K, P) of that camera; its pose comes on /tf_static")
BEV_IMAGE = TopicSpec(
    name="bev/image", typename="sensor_msgs/msg/Image", rate="per frame",
    producer="perception (g)", consumers="IL, recorder", qos=SENSOR_QOS,
    description="ego-centred bird's-eye view stitched from the surround cameras")
DETECTIONS = TopicSpec(
    name="perception/detections", typename="vision_msgs/msg/Detection2DArray", rate="per frame",
    producer="perception (h)", consumers="CO, HSA",
    description="oriented obstacle boxes in metres (odom frame), track ids in Detection2D.id")
MARKERS = TopicSpec(
    name="perception/markers", typename="visualization_msgs/msg/MarkerArray", rate="per frame",
    producer="perception", consumers="viewers (Foxglove, rviz2)")
GT_DETECTIONS = TopicSpec(
    name="ground_truth/detections", typename="vision_msgs/msg/Detection2DArray", rate="per frame",
    producer="twin", consumers="CO (--boxes ground-truth), perception scoring",
    description="the twin's obstacle boxes, in the same form as perception/detections")
GT_OBJECT_ODOM = TopicSpec(
    name="ground_truth/objects/{object}/odom", typename="nav_msgs/msg/Odometry", rate="per frame",
    producer="twin", consumers="scoring, recorder",
    description="true pose and velocity of each obstacle (object ids obj1, obj2, ...)")
GT_SEGMENTATION = TopicSpec(
    name="ground_truth/camera/{camera}/segmentation", typename="sensor_msgs/msg/Image",
    rate="per frame", producer="twin", consumers="perception scoring", qos=SENSOR_QOS,
    description="per-pixel object ids (32SC1) of that camera")
ODOM = TopicSpec(
    name="odom", typename="nav_msgs/msg/Odometry", rate="per frame (twin) / 50 Hz (car)",
    producer="twin (ground truth) or bridge (CAN feedback)", consumers="controller, recorder",
    description="pose of base_link (rear-axle midpoint) in odom; twist in base_link")
CONTROL_CMD = TopicSpec(
    name="control/cmd", typename="carla_msgs/msg/CarlaEgoVehicleControl", rate="per frame",
    producer="controller (icoil drive)", consumers="twin or bridge",
    description="throttle, steer (>0 right, CARLA), brake, reverse; header.stamp = the frame it answers")
CONTROL_ENABLE = TopicSpec(
    name="control/enable", typename="std_msgs/msg/Bool", rate="on change",
    producer="operator / launcher", consumers="bridge",
    description="explicit (re-)engage of drive-by-wire after a stop or fault")
ICOIL_STATUS = TopicSpec(
    name="icoil/status", typename="icoil_msgs/msg/ControllerStatus", rate="per frame",
    producer="controller", consumers="recorder, viewers",
    description="mode, U_i, C_i, ratio, lambda, guard frames left, solve times")
IL_PROBABILITIES = TopicSpec(
    name="il/probabilities", typename="std_msgs/msg/Float32MultiArray", rate="per frame",
    producer="IL node", consumers="HSA, recorder", description="softmax over the M action classes")
PLAN = TopicSpec(
    name="planning/path", typename="nav_msgs/msg/Path", rate="on (re)plan",
    producer="CO", consumers="viewers, recorder", description="reference path into the slot")
PARKING_TASK = TopicSpec(
    name="parking/task", typename="icoil_msgs/msg/ParkingTask", rate="1 Hz and on change",
    producer="twin (or the operator on the car)", consumers="controller",
    description="goal pose, goal slot and the drivable rectangle")
EPISODE_STATUS = TopicSpec(
    name="episode/status", typename="icoil_msgs/msg/EpisodeStatus", rate="per frame",
    producer="twin", consumers="launchers, recorder, evaluation")
VEHICLE_STATUS = TopicSpec(
    name="vehicle/status", typename="icoil_msgs/msg/VehicleStatus", rate="20-50 Hz",
    producer="twin or bridge", consumers="controller, recorder")
INITIAL_POSE = TopicSpec(
    name="initialpose", typename="geometry_msgs/msg/PoseWithCovarianceStamped", rate="on demand",
    producer="operator (rviz 2D pose estimate) or the twin in plant mode", consumers="bridge",
    description="resets the bridge's wheel odometry to this pose of base_link in odom")
BATTERY = TopicSpec(
    name="vehicle/battery", typename="sensor_msgs/msg/BatteryState", rate="2 Hz",
    producer="bridge", consumers="operators, recorder")
PLANT_ACTUATION = TopicSpec(
    name="plant/actuation", typename="ackermann_msgs/msg/AckermannDriveStamped", rate="50 Hz",
    producer="ECU emulator (--plant twin)", consumers="twin (--plant)",
    description="target speed (m/s, signed), |acceleration| toward it (m/s^2), bicycle "
                "steering angle (rad, CCW+) and its rate")
PLANT_STATE = TopicSpec(
    name="plant/state", typename="icoil_msgs/msg/VehicleStatus", rate="per twin frame (20 Hz)",
    producer="twin (--plant)", consumers="ECU emulator (--plant twin)",
    description="the twin car's true speed, steering angle and gear")
PLANT_IMU = TopicSpec(
    name="plant/imu", typename="sensor_msgs/msg/Imu", rate="per twin frame (20 Hz)",
    producer="twin (--plant)", consumers="ECU emulator (--plant twin)",
    description="the twin car's true yaw rate (angular_velocity.z, rad/s CCW), its gyro")
CAN_RX = TopicSpec(
    name="can/rx", typename="can_msgs/msg/Frame", rate="as received",
    producer="bridge", consumers="recorder, CAN replay", description="raw frames read from the bus")
CAN_TX = TopicSpec(
    name="can/tx", typename="can_msgs/msg/Frame", rate="as sent",
    producer="bridge", consumers="recorder", description="raw frames the bridge wrote")
CLOCK = TopicSpec(
    name="/clock", typename="rosgraph_msgs/msg/Clock", rate="per frame (lockstep)",
    producer="twin", consumers="every node using sim time")
TF = TopicSpec(
    name="/tf", typename="tf2_msgs/msg/TFMessage", rate="per frame",
    producer="twin / bridge", consumers="viewers", description="odom -> base_link")
TF_STATIC = TopicSpec(
    name="/tf_static", typename="tf2_msgs/msg/TFMessage", rate="1 Hz",
    producer="twin / camera driver", consumers="perception, viewers",
    description="base_link -> camera optical frames")
DIAGNOSTICS = TopicSpec(
    name="/diagnostics", typename="diagnostic_msgs/msg/DiagnosticArray", rate="1-10 Hz",
    producer="every node", consumers="operators, recorder",
    description="counters of bad input (malformed payloads, NaN commands, CAN faults), health")

ALL: tuple[TopicSpec, ...] = (
    CAMERA_IMAGE, CAMERA_INFO, BEV_IMAGE, DETECTIONS, MARKERS, GT_DETECTIONS, GT_SEGMENTATION,
    GT_OBJECT_ODOM, ODOM, CONTROL_CMD, CONTROL_ENABLE, ICOIL_STATUS, IL_PROBABILITIES, PLAN, PARKING_TASK,
    EPISODE_STATUS, VEHICLE_STATUS, CAN_RX, CAN_TX, INITIAL_POSE, BATTERY, PLANT_ACTUATION, PLANT_STATE, PLANT_IMU,
    CLOCK, TF, TF_STATIC, DIAGNOSTICS,
)

#: The surround camera set (parking systems use four).
CAMERAS = ("front", "rear", "left", "right")


def markdown_table() -> str:
    """The contract as the Markdown table docs/keyspace.md carries."""
    rows = ["| topic | type | rate | producer | consumers |", "|---|---|---|---|---|"]
    for t in ALL:
        name = t.name if t.name.startswith("/") else f"<ns>/{t.name}"
        rows.append(f"| `{name}` | {t.typename} | {t.rate} | {t.producer} | {t.consumers} |")
    return "\n".join(rows)
