"""Builders and readers for the messages the project uses most.

rosbags message classes want every field; these helpers fill headers from integer
nanoseconds, turn numpy images into sensor_msgs/Image and back, and build the command,
odometry and detection messages with the project's conventions (SI units, odom frame,
yaw counter-clockwise from +x).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .types import msg_class

_ENCODINGS = {  # encoding -> (dtype, channels)
    "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1), "16UC1": (np.uint16, 1), "32FC1": (np.float32, 1),
    "32SC1": (np.int32, 1),
}


def T(typename: str):
    """Short alias of :func:`keyspace.types.msg_class`."""
    return msg_class(typename)


def time_msg(stamp_ns: int):
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return T("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (or a Header) -> integer ns."""
    stamp = getattr(stamp, "stamp", stamp)
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header(stamp: int, frame_id: str = ""):
    return T("std_msgs/msg/Header")(stamp=time_msg(stamp), frame_id=frame_id)


def image(array: np.ndarray, stamp: int, frame_id: str, encoding: str = "rgb8"):
    """sensor_msgs/Image from an H x W (x C) array."""
    dtype, channels = _ENCODINGS[encoding]
    arr = np.ascontiguousarray(array, dtype=dtype)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise ValueError(f"{encoding} needs H x W x {channels}, got shape {array.shape}")
    h, w, _ = arr.shape
    return T("sensor_msgs/msg/Image")(
        header=header(stamp, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=w * channels * arr.dtype.itemsize, data=arr.reshape(-1).view(np.uint8))


def image_array(msg) -> np.ndarray:
    """sensor_msgs/Image -> H x W x C (or H x W for one channel) array, validated."""
    if msg.encoding not in _ENCODINGS:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    dtype, channels = _ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    row = msg.width * channels * itemsize
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise ValueError(f"image {msg.width}x{msg.height} {msg.encoding}: "
                         f"{len(msg.data)} bytes, step {msg.step} is too short")
    raw = np.asarray(msg.data, dtype=np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    arr = raw[:, :row].copy().view(dtype).reshape(msg.height, msg.width, channels)
    return arr[:, :, 0] if channels == 1 else arr


def quaternion_from_yaw(yaw: float):
    return T("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def yaw_from_quaternion(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose(x: float, y: float, yaw: float, z: float = 0.0):
    return T("geometry_msgs/msg/Pose")(
        position=T("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z)),
        orientation=quaternion_from_yaw(yaw))


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0):
    return T("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def odometry(stamp: int, x: float, y: float, yaw: float, v: float, yaw_rate: float,
             frame_id: str = "odom", child_frame_id: str = "base_link"):
    """nav_msgs/Odometry of base_link (rear-axle midpoint): pose in ``frame_id``, twist in
    ``child_frame_id`` (``v`` signed forward speed m/s, ``yaw_rate`` rad/s)."""
    cov = np.zeros(36, dtype=np.float64)
    return T("nav_msgs/msg/Odometry")(
        header=header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=T("geometry_msgs/msg/PoseWithCovariance")(pose=pose(x, y, yaw), covariance=cov),
        twist=T("geometry_msgs/msg/TwistWithCovariance")(
            twist=T("geometry_msgs/msg/Twist")(linear=vector3(v), angular=vector3(0, 0, yaw_rate)),
            covariance=cov.copy()))


def odometry_state(msg) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, v, yaw_rate) from nav_msgs/Odometry."""
    p = msg.pose.pose
    return (p.position.x, p.position.y, yaw_from_quaternion(p.orientation),
            msg.twist.twist.linear.x, msg.twist.twist.angular.z)


def vehicle_control(stamp: int, throttle: float = 0.0, steer: float = 0.0, brake: float = 0.0,
                    reverse: bool = False, hand_brake: bool = False, frame_id: str = ""):
    """carla_msgs/CarlaEgoVehicleControl (the paper's action vector). CARLA's convention:
    ``steer > 0`` turns right."""
    return T("carla_msgs/msg/CarlaEgoVehicleControl")(
        header=header(stamp, frame_id), throttle=float(throttle), steer=float(steer),
        brake=float(brake), hand_brake=bool(hand_brake), reverse=bool(reverse), gear=-1 if reverse else 1,
        manual_gear_shift=False)


def detection(stamp: int, frame_id: str, x: float, y: float, yaw: float, length: float,
              width: float, class_id: str, score: float = 1.0, object_id: str = ""):
    """One vision_msgs/Detection2D in a metric frame (``odom`` or ``base_link``): bbox centre
    (m), ``size_x`` = length along the box heading, ``size_y`` = width (m), ``theta`` = yaw
    (rad, CCW). The hypothesis carries the class, score and the same centre pose; ``id`` is
    the track id, stable across frames (consumers estimate velocity from it)."""
    hyp = T("vision_msgs/msg/ObjectHypothesisWithPose")(
        hypothesis=T("vision_msgs/msg/ObjectHypothesis")(class_id=class_id, score=float(score)),
        pose=T("geometry_msgs/msg/PoseWithCovariance")(pose=pose(x, y, yaw),
                                                         covariance=np.zeros(36, dtype=np.float64)))
    bbox = T("vision_msgs/msg/BoundingBox2D")(
        center=T("vision_msgs/msg/Pose2D")(
            position=T("vision_msgs/msg/Point2D")(x=float(x), y=float(y)), theta=float(yaw)),
        size_x=float(length), size_y=float(width))
    return T("vision_msgs/msg/Detection2D")(header=header(stamp, frame_id), results=[hyp],
                                            bbox=bbox, id=object_id)


def detection_box(det) -> tuple[float, float, float, float, float, str, float, str]:
    """(x, y, yaw, length, width, class_id, score, id) of a vision_msgs/Detection2D."""
    hyp = det.results[0].hypothesis if det.results else None
    c = det.bbox.center
    return (c.position.x, c.position.y, c.theta, det.bbox.size_x, det.bbox.size_y,
            hyp.class_id if hyp else "", hyp.score if hyp else 0.0, det.id)


def detection_array(stamp: int, frame_id: str, detections: Iterable[Any]):
    return T("vision_msgs/msg/Detection2DArray")(header=header(stamp, frame_id),
                                                 detections=list(detections))


def clock(stamp: int):
    return T("rosgraph_msgs/msg/Clock")(clock=time_msg(stamp))


def string(text: str):
    return T("std_msgs/msg/String")(data=text)


def diagnostic_array(stamp: int, statuses: Sequence[tuple[int, str, str, str, dict[str, Any]]]):
    """diagnostic_msgs/DiagnosticArray from (level, name, message, hardware_id, values)."""
    KV = T("diagnostic_msgs/msg/KeyValue")
    S = T("diagnostic_msgs/msg/DiagnosticStatus")
    return T("diagnostic_msgs/msg/DiagnosticArray")(
        header=header(stamp), status=[
            S(level=int(level), name=name, message=message, hardware_id=hw,
              values=[KV(key=str(k), value=str(v)) for k, v in values.items()])
            for level, name, message, hw, values in statuses])
