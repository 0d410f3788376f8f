"""The episode record: the contract other tools judge runs from (``icoil twin --out FILE.json``).

Stable keys of :meth:`EpisodeRecord.to_dict` (never rename; only add):
``seed``, ``level``, ``outcome`` ("success" | "collision" | "timeout" | None while running),
``parking_time_s`` (float, sim seconds at which the successful hold began; None unless
success), ``final_pose_error`` ({"position_m", "heading_deg"}: base_link against the goal
pose at the end), ``sim_time_s``, ``start_kind``, ``start_pose`` ([x, y, yaw]),
``goal_slot``, ``goal_pose`` ([x, y, yaw]), ``n_static``, ``n_moving``, ``n_obstacles``,
``collisions`` ([{"object_id", "kind"}]), ``invalid_commands``, ``stale_command_frames``,
``trajectory_hash`` (sha256 hex), ``command_latency_ms`` ({"p50", "max"}: lockstep, the wall
time from a frame on the wire to the command answering it; None otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["EpisodeRecord", "RECORD_KEYS"]

RECORD_KEYS = ("seed", "level", "outcome", "parking_time_s", "final_pose_error", "sim_time_s", "start_kind",
               "start_pose", "goal_slot", "goal_pose", "n_static", "n_moving", "n_obstacles", "collisions",
               "invalid_commands", "stale_command_frames", "trajectory_hash", "command_latency_ms")


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """One episode's result (units in the names: m, deg, s)."""

    seed: int
    level: str
    outcome: str | None
    parking_time_s: float | None
    position_error_m: float
    heading_error_deg: float
    sim_time_s: float
    start_kind: str
    start_pose: tuple[float, float, float]
    goal_slot: int
    goal_pose: tuple[float, float, float]
    n_static: int
    n_moving: int
    collisions: tuple[tuple[int, str], ...] = ()
    invalid_commands: int = 0
    stale_command_frames: int = 0
    trajectory_hash: str = ""
    command_latency_ms: tuple[float, float] | None = None   # (p50, max), lockstep only

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the keys in RECORD_KEYS."""
        return {
            "seed": self.seed,
            "level": self.level,
            "outcome": self.outcome,
            "parking_time_s": self.parking_time_s,
            "final_pose_error": {"position_m": self.position_error_m, "heading_deg": self.heading_error_deg},
            "sim_time_s": self.sim_time_s,
            "start_kind": self.start_kind,
            "start_pose": list(self.start_pose),
            "goal_slot": self.goal_slot,
            "goal_pose": list(self.goal_pose),
            "n_static": self.n_static,
            "n_moving": self.n_moving,
            "n_obstacles": self.n_static + self.n_moving,
            "collisions": [{"object_id": i, "kind": k} for i, k in self.collisions],
            "invalid_commands": self.invalid_commands,
            "stale_command_frames": self.stale_command_frames,
            "trajectory_hash": self.trajectory_hash,
            "command_latency_ms": None if self.command_latency_ms is None else
            {"p50": self.command_latency_ms[0], "max": self.command_latency_ms[1]},
        }
