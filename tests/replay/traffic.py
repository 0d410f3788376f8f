"""The demo's topic mix as messages: 4 camera images 160x120 rgb8, odom, boxes, command, status."""

from __future__ import annotations

import numpy as np

from keyspace import msgs
from keyspace.keys import SENSOR_QOS, DEFAULT_QOS
from keyspace.msgs import T

NS = "/twin"
CAMERAS = ("front", "rear", "left", "right")
IMAGE = "sensor_msgs/msg/Image"
ODOM = "nav_msgs/msg/Odometry"
BOXES = "vision_msgs/msg/Detection2DArray"
CMD = "carla_msgs/msg/CarlaEgoVehicleControl"
STATUS = "icoil_msgs/msg/ControllerStatus"


def topic_mix(ns: str = NS) -> list[tuple[str, str, object]]:
    """(topic, type, qos) of one frame's traffic."""
    out = [(f"{ns}/camera/{c}/image_raw", IMAGE, SENSOR_QOS) for c in CAMERAS]
    out += [(f"{ns}/odom", ODOM, DEFAULT_QOS), (f"{ns}/ground_truth/detections", BOXES, DEFAULT_QOS),
            (f"{ns}/control/cmd", CMD, DEFAULT_QOS), (f"{ns}/icoil/status", STATUS, DEFAULT_QOS)]
    return out


def status(stamp: int, mode: int, uncertainty: float):
    return T(STATUS)(header=msgs.header(stamp, "base_link"), mode=mode, uncertainty=uncertainty,
                     complexity=2.0, ratio=uncertainty / 2.0, lambda_threshold=0.4,
                     guard_frames_left=0, entropy=uncertainty, il_solve_time_s=0.01,
                     co_solve_time_s=0.05, frame_stamp_ns=stamp, expected_latency_ns=0,
                     latency_ns=0, detail=f"f{stamp}")


def frame_messages(i: int, stamp: int, ns: str = NS) -> dict[str, object]:
    """Topic -> message of frame ``i`` (deterministic in ``i``)."""
    rng = np.random.default_rng(i)
    out = {}
    for c in CAMERAS:
        out[f"{ns}/camera/{c}/image_raw"] = msgs.image(
            rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), stamp, f"{c}_optical")
    x, y = -1.5 + 0.02 * i, 0.9 - 0.01 * i
    out[f"{ns}/odom"] = msgs.odometry(stamp, x, y, 0.01 * i, 0.4, 0.0)
    out[f"{ns}/ground_truth/detections"] = msgs.detection_array(stamp, "odom", [
        msgs.detection(stamp, "odom", 0.75, -0.4, 1.57, 0.46, 0.29, "parked_car", 1.0, "4"),
        msgs.detection(stamp, "odom", -0.25, -0.4, 1.57, 0.46, 0.29, "parked_car", 1.0, "6")])
    out[f"{ns}/control/cmd"] = msgs.vehicle_control(stamp, throttle=0.3 + 0.01 * (i % 10),
                                                    steer=-0.2 + 0.05 * (i % 8), brake=0.0,
                                                    reverse=i % 5 == 0)
    out[f"{ns}/icoil/status"] = status(stamp, i % 2, 0.1 * (i % 7))
    return out
