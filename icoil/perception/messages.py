"""Key-space message conversions of perception: calibration in, boxes and markers out."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from keyspace import msgs

from .tracker import Track

__all__ = ["transform_matrix", "camera_intrinsics", "detections_msg", "markers_msg"]

_COLOURS = {"parked_car": (0.9, 0.1, 0.1), "pedestrian": (1.0, 0.85, 0.1)}
_HEIGHTS = {"parked_car": 0.12, "pedestrian": 0.18}


def transform_matrix(tf) -> np.ndarray:
    """4x4 from a geometry_msgs/Transform (translation + unit quaternion)."""
    t, q = tf.translation, tf.rotation
    x, y, z, w = q.x, q.y, q.z, q.w
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("degenerate quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = (t.x, t.y, t.z)
    return T


def camera_intrinsics(info) -> tuple[np.ndarray, int, int]:
    """(K 3x3, width, height) of a sensor_msgs/CameraInfo."""
    K = np.asarray(info.k, dtype=np.float64)
    if K.size != 9:
        raise ValueError(f"camera_info k has {K.size} values")
    return K.reshape(3, 3), int(info.width), int(info.height)


def detections_msg(stamp_ns: int, frame_id: str, tracks: Sequence[Track]):
    """vision_msgs/Detection2DArray of tracks in ``frame_id`` (odom): id = track id."""
    return msgs.detection_array(stamp_ns, frame_id, [
        msgs.detection(stamp_ns, frame_id, t.x_m, t.y_m, t.yaw_rad, t.length_m, t.width_m, t.class_id, t.score,
                       str(t.track_id)) for t in tracks])


def markers_msg(stamp_ns: int, frame_id: str, tracks: Sequence[Track]):
    """visualization_msgs/MarkerArray: a DELETEALL, then one box per track (ns "perception")."""
    M = msgs.T("visualization_msgs/msg/Marker")
    C = msgs.T("std_msgs/msg/ColorRGBA")
    dur = msgs.T("builtin_interfaces/msg/Duration")

    def marker(mid: int, action: int, t: Track | None = None):
        if t is None:
            pose, scale, col, mtype = msgs.pose(0, 0, 0), msgs.vector3(1, 1, 1), C(r=0.0, g=0.0, b=0.0, a=0.0), M.CUBE
        else:
            h = _HEIGHTS.get(t.class_id, 0.15)
            pose = msgs.pose(t.x_m, t.y_m, t.yaw_rad, h / 2)
            scale = msgs.vector3(t.length_m, t.width_m, h)
            r, g, b = _COLOURS.get(t.class_id, (0.2, 0.6, 1.0))
            col = C(r=r, g=g, b=b, a=0.6)
            mtype = M.CYLINDER if t.class_id == "pedestrian" else M.CUBE
        return M(header=msgs.header(stamp_ns, frame_id), ns="perception", id=mid, type=mtype, action=action,
                 pose=pose, scale=scale, color=col, lifetime=dur(sec=0, nanosec=0), frame_locked=False, points=[],
                 colors=[], texture_resource="", texture=msgs.T("sensor_msgs/msg/CompressedImage")(
                     header=msgs.header(0), format="", data=np.zeros(0, np.uint8)),
                 uv_coordinates=[], text=t.class_id if t else "", mesh_resource="",
                 mesh_file=msgs.T("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
                 mesh_use_embedded_materials=False)

    return msgs.T("visualization_msgs/msg/MarkerArray")(
        markers=[marker(0, M.DELETEALL)] + [marker(t.track_id, M.ADD, t) for t in tracks])
