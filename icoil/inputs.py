"""What a controller reads off the key space, turned into the controller cores' types.

Boxes come as vision_msgs/Detection2DArray from either the twin's ground truth or perception;
the controller does not care which (the topic is the only difference). vision_msgs has no
velocity field, so velocities are estimated here from the track ids across frames.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

from keyspace import msgs
from keyspace.ratelimit import RateLimitedLog

from icoil.co.errors import InvalidBoxError
from icoil.co.geometry import Box, LotBounds, Pose2D

log = logging.getLogger(__name__)

#: Classes that are not obstacles to avoid (the walls are handled as the lot bounds).
IGNORED_CLASSES = frozenset({"wall"})
#: Classes that move on their own (held in the blind spot when they vanish next to the car).
MOVING_CLASSES = frozenset({"pedestrian", "cyclist"})


@dataclass
class _Track:
    t_ns: int
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    box: Box | None = None


class BoxVelocityEstimator:
    """Boxes from a Detection2DArray, with constant-velocity estimates per track id.

    A detection with NaN/inf or a non-positive size is rejected (counted in ``invalid``); when
    its id was seen before, the last good box of that id, moved on at its velocity, stands in
    for it, so a bad message never makes an obstacle vanish. ``alpha`` smooths velocities.
    """

    def __init__(self, alpha: float = 0.5, max_age_s: float = 1.0, blind_zone_m: float = 0.6,
                 blind_hold_s: float = 3.0, reappear_m: float = 0.15):
        self.alpha, self.max_age_ns = alpha, int(max_age_s * 1e9)
        self.blind_zone_m, self.blind_hold_ns, self.reappear_m = blind_zone_m, int(blind_hold_s * 1e9), reappear_m
        self.tracks: dict[str, _Track] = {}
        self.held: dict[str, tuple[int, Box]] = {}  # id -> (time it vanished, its last box, at rest)
        self._released: set[str] = set()  # held, then let go: not held again until seen again
        self.invalid = 0
        self.held_total = 0
        self._warn = RateLimitedLog(log, 2.0)

    def reset(self) -> None:
        self.tracks.clear()
        self.held.clear()
        self._released.clear()

    def update(self, msg, ego_xy: tuple[float, float] | None = None) -> list[Box]:
        """Boxes of ``msg``; with ``ego_xy``, a moving obstacle that vanishes within
        ``blind_zone_m`` of the car (a pedestrian in the cameras' blind spot beside the bumper)
        is held where it was last seen, at rest, for ``blind_hold_s``, or until a detection of
        its class reappears within ``reappear_m``: an obstacle the car can no longer see is not
        an obstacle that went away."""
        out = self._update(msg)
        if ego_xy is None:
            return out
        t_ns = msgs.stamp_ns(msg.header)
        seen = {b.id for b in out}
        self._released -= seen
        for oid, tr in self.tracks.items():
            if (oid not in seen and oid not in self.held and oid not in self._released
                    and tr.box is not None and tr.t_ns < t_ns
                    and tr.box.kind in MOVING_CLASSES
                    and math.hypot(tr.box.x - ego_xy[0], tr.box.y - ego_xy[1]) <= self.blind_zone_m):
                self.held[oid] = (t_ns, dataclasses.replace(tr.box, vx=0.0, vy=0.0))
                self.held_total += 1
        for oid, (since, box) in list(self.held.items()):
            back = oid in seen or any(b.kind == box.kind and math.hypot(b.x - box.x, b.y - box.y) <= self.reappear_m
                                      for b in out)
            if back or t_ns - since > self.blind_hold_ns or t_ns < since:
                del self.held[oid]
                self._released.add(oid)
            else:
                out.append(box)
        return out

    def _update(self, msg) -> list[Box]:
        t_ns = msgs.stamp_ns(msg.header)
        out: list[Box] = []
        for i, det in enumerate(msg.detections):
            x, y, yaw, length, width, cls, score, oid = msgs.detection_box(det)
            oid = oid or f"anon{i}"
            if cls in IGNORED_CLASSES:
                continue
            tr = self.tracks.get(oid)
            try:
                box = Box(x=x, y=y, yaw=yaw, length_m=length, width_m=width, kind=cls or "obstacle", id=oid)
            except InvalidBoxError as exc:
                self.invalid += 1
                self._warn.warning("invalid box %s rejected (%d so far): %s", oid, self.invalid, exc)
                if tr is not None and tr.box is not None and t_ns - tr.t_ns <= self.max_age_ns:
                    out.append(tr.box.at((t_ns - tr.t_ns) / 1e9))
                continue
            if tr is None or t_ns <= tr.t_ns or t_ns - tr.t_ns > self.max_age_ns:
                tr = self.tracks[oid] = _Track(t_ns, x, y)
            else:
                dt = (t_ns - tr.t_ns) / 1e9
                a = self.alpha
                tr.vx = a * (x - tr.x) / dt + (1 - a) * tr.vx
                tr.vy = a * (y - tr.y) / dt + (1 - a) * tr.vy
                tr.t_ns, tr.x, tr.y = t_ns, x, y
            box = Box(x=x, y=y, yaw=yaw, length_m=length, width_m=width, vx=tr.vx, vy=tr.vy,
                      kind=box.kind, id=oid)
            tr.box = box
            out.append(box)
        return out


def parking_task(msg, centre_in_slot: bool = True):
    """icoil_msgs/ParkingTask -> icoil.co ParkingTask (goal pose, lot bounds).

    With ``centre_in_slot`` the controller aims at the slot's centre along the goal heading (the
    footprint's centre on the slot centre: equal margins to the back curb and the open end)
    instead of the task's goal depth, keeping the goal's lateral position and heading. The twin's
    goal leaves 8 cm behind the car; an actuation delay of one 50 ms frame (the vcan HIL loop,
    docs/hil.md) made the car stop up to 8.4 cm deeper than aimed and touch the curb. Success is
    judged on the slot, not on the goal depth (docs/co.md)."""
    from icoil.co.controller import ParkingTask
    from icoil.co.geometry import Footprint

    vals = (msg.goal.x, msg.goal.y, msg.goal.theta, msg.bounds_x_min, msg.bounds_x_max, msg.bounds_y_min,
            msg.bounds_y_max)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("parking task with non-finite values")
    gx, gy, gyaw = msg.goal.x, msg.goal.y, msg.goal.theta
    slot = (msg.slot_center.x, msg.slot_center.y, msg.slot_depth_m)
    if centre_in_slot and all(math.isfinite(v) for v in slot) and msg.slot_depth_m > 0:
        fp = Footprint()
        ux, uy = math.cos(gyaw), math.sin(gyaw)
        # the footprint's centre lies (length/2 - rear overhang) ahead of base_link
        ahead = fp.LENGTH_M / 2 - fp.REAR_OVERHANG_M
        along = (msg.slot_center.x - gx) * ux + (msg.slot_center.y - gy) * uy - ahead
        gx, gy = gx + along * ux, gy + along * uy
    return ParkingTask(goal=Pose2D(x=gx, y=gy, yaw=gyaw),
                       lot=LotBounds(x_min=msg.bounds_x_min, x_max=msg.bounds_x_max,
                                     y_min=msg.bounds_y_min, y_max=msg.bounds_y_max))
