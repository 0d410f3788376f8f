"""The judge: collision, success, timeout, parking time and pose error. Pure: poses, speed and
contacts in, status out, so it judges placed poses as well as driven ones.

Rules (docs/twin.md):
- collision: any contact of the ego car with a parked car, a pedestrian or a wall ends the
  episode at once (it wins over success in the same frame);
- success: the whole footprint box inside the goal slot (between the inner edges of its lines
  when ``inside_line_inner_edges``, else their centres; the slot's open end y_max counts as a
  line), heading error <= heading_tol_deg, |speed| < still_speed_mps, all held for hold_s;
  parking_time_s = sim time when that hold began;
- timeout: no outcome by timeout_s of sim time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from twin.config import JudgeConfig, LotConfig, VehicleConfig
from twin.geometry import box_corners, wrap_angle
from twin.lot import SlotRect, slot_rect

__all__ = ["Contact", "EpisodeStatus", "Judge", "footprint_in_slot", "pose_error", "SUCCESS", "COLLISION",
           "TIMEOUT"]

SUCCESS, COLLISION, TIMEOUT = "success", "collision", "timeout"


@dataclass(frozen=True, kw_only=True)
class Contact:
    """A contact of the ego car with object ``object_id`` of ``kind`` at a world point (m)."""

    object_id: int
    kind: str
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class EpisodeStatus:
    """The judge's view after a frame. ``outcome`` is None while the episode runs."""

    outcome: str | None
    sim_time_s: float
    parking_time_s: float | None
    position_error_m: float
    heading_error_deg: float
    in_slot: bool
    heading_ok: bool
    still: bool
    held_s: float
    collisions: tuple[Contact, ...]


def footprint_in_slot(x_m: float, y_m: float, yaw_rad: float, vehicle: VehicleConfig, slot: SlotRect,
                      margin_m: float = 0.0) -> bool:
    """True when all four footprint corners lie within the slot shrunk by ``margin_m``."""
    corners = box_corners(x_m, y_m, yaw_rad, vehicle.footprint_x_min_m, vehicle.footprint_x_max_m,
                          vehicle.footprint_half_width_m)
    return bool(((corners[:, 0] >= slot.x_min_m + margin_m) & (corners[:, 0] <= slot.x_max_m - margin_m)
                 & (corners[:, 1] >= slot.y_min_m + margin_m) & (corners[:, 1] <= slot.y_max_m - margin_m)).all())


def pose_error(x_m: float, y_m: float, yaw_rad: float, goal: tuple[float, float, float]) -> tuple[float, float]:
    """(position error m of base_link, absolute heading error deg) against the goal pose."""
    return math.hypot(x_m - goal[0], y_m - goal[1]), abs(math.degrees(wrap_angle(yaw_rad - goal[2])))


class Judge:
    """Feed :meth:`update` once per control frame; the outcome latches."""

    def __init__(self, *, judge: JudgeConfig, lot: LotConfig, vehicle: VehicleConfig, goal_slot: int,
                 goal: tuple[float, float, float]) -> None:
        self.cfg, self.vehicle, self.goal = judge, vehicle, goal
        self.slot = slot_rect(lot, goal_slot)
        self.margin_m = lot.line_width_m / 2 if judge.inside_line_inner_edges else 0.0
        self._hold_ns = round(judge.hold_s * 1e9)
        self._timeout_ns = round(judge.timeout_s * 1e9)
        self._since_ns: int | None = None
        self._final: EpisodeStatus | None = None
        self._last: EpisodeStatus | None = None

    @property
    def outcome(self) -> str | None:
        return self._final.outcome if self._final else None

    @property
    def last(self) -> EpisodeStatus | None:
        return self._final or self._last

    def update(self, *, t_ns: int, x_m: float, y_m: float, yaw_rad: float, speed_mps: float,
               contacts: Iterable[Contact] = ()) -> EpisodeStatus:
        """Judge the frame at sim time ``t_ns`` (ns) for the ego pose (world, base_link)."""
        if self._final is not None:
            return self._final
        contacts = tuple(contacts)
        pos_err, head_err = pose_error(x_m, y_m, yaw_rad, self.goal)
        inside = footprint_in_slot(x_m, y_m, yaw_rad, self.vehicle, self.slot, self.margin_m)
        heading_ok = head_err <= self.cfg.heading_tol_deg
        still = abs(speed_mps) < self.cfg.still_speed_mps
        if inside and heading_ok and still:
            if self._since_ns is None:
                self._since_ns = t_ns
        else:
            self._since_ns = None
        held_ns = 0 if self._since_ns is None else t_ns - self._since_ns
        outcome, parking = None, None
        if contacts:
            outcome = COLLISION
        elif self._since_ns is not None and held_ns >= self._hold_ns:
            outcome, parking = SUCCESS, self._since_ns / 1e9
        elif t_ns >= self._timeout_ns:
            outcome = TIMEOUT
        status = EpisodeStatus(outcome=outcome, sim_time_s=t_ns / 1e9, parking_time_s=parking,
                               position_error_m=pos_err, heading_error_deg=head_err, in_slot=inside,
                               heading_ok=heading_ok, still=still, held_s=held_ns / 1e9, collisions=contacts)
        self._last = status
        if outcome is not None:
            self._final = status
        return status
