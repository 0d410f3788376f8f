"""A safety check on IL's command, for iCOIL (not in the paper; docs/hsa.md says why).

HSA hands IL the frames where IL is confident relative to the scene's complexity. Confidence is
not safety: a confident IL command can still drive the car into a box that perception sees.
Before an IL command is executed it is rolled out for ``horizon_s`` with the shared powertrain
model (the twin's and the car's: target speed throttle x 1 m/s, 1.5 m/s^2 drive, 3 m/s^2 brake
and gear change, 0.5 m/s^2 coast, steering servo 4 rad/s) and the kinematic bicycle; if the
covering circles come closer than ``clearance_m`` to any box (moved at its velocity) or a
footprint corner leaves the lot, and the car would be closer than it is now, CO's command is
executed instead. Pure: data in, verdict out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from icoil.co.geometry import Footprint, LotBounds, boxes_to_rows, box_distance, wall_clearance
from icoil.co.lowlevel import Command

__all__ = ["ShieldConfig", "ShieldVerdict", "rollout", "check_command"]


@dataclass(frozen=True, kw_only=True)
class ShieldConfig:
    """Rollout length and margins (s, m); powertrain constants of the scale car (m/s, m/s^2, rad)."""

    horizon_s: float = 1.0
    dt_s: float = 0.05
    clearance_m: float = 0.02
    wall_margin_m: float = 0.0
    max_speed_mps: float = 1.0
    max_steer_rad: float = 0.5
    steer_rate_rps: float = 4.0
    drive_accel_mps2: float = 1.5
    brake_decel_mps2: float = 3.0
    coast_decel_mps2: float = 0.5
    gear_switch_speed_mps: float = 0.05

    def __post_init__(self) -> None:
        if not (self.horizon_s > 0 and self.dt_s > 0 and self.clearance_m >= 0):
            raise ValueError(f"bad shield config: {self}")


@dataclass(frozen=True)
class ShieldVerdict:
    safe: bool
    clearance_m: float      # worst clearance along the rollout (boxes and walls), m
    start_clearance_m: float


def _towards(v: float, target: float, step: float) -> float:
    return min(v + step, target) if v < target else max(v - step, target)


def rollout(ego, command: Command, cfg: ShieldConfig = ShieldConfig(),
            fp: Footprint = Footprint()) -> np.ndarray:
    """(S + 1, 5) states (x, y, yaw, v, delta) from ``ego`` under a constant ``command``."""
    x, y, yaw, v = (float(e) for e in ego[:4])
    delta = float(ego[4]) if len(ego) > 4 and ego[4] is not None else -command.steer * cfg.max_steer_rad
    want_rev = bool(command.reverse)
    target_delta = -float(np.clip(command.steer, -1, 1)) * cfg.max_steer_rad
    v_cmd = float(np.clip(command.throttle, 0, 1)) * cfg.max_speed_mps * (-1.0 if want_rev else 1.0)
    n = max(1, int(round(cfg.horizon_s / cfg.dt_s)))
    dt = cfg.dt_s
    out = np.empty((n + 1, 5))
    out[0] = x, y, yaw, v, delta
    for k in range(1, n + 1):
        v0 = v
        wrong_gear = (v > cfg.gear_switch_speed_mps and want_rev) or (v < -cfg.gear_switch_speed_mps and not want_rev)
        if command.hand_brake or command.brake > 0 or wrong_gear:
            rate = cfg.brake_decel_mps2 * (1.0 if (command.hand_brake or wrong_gear) else float(command.brake))
            v = _towards(v, 0.0, rate * dt)
        elif command.throttle <= 0:
            v = _towards(v, 0.0, cfg.coast_decel_mps2 * dt)
        else:
            v = _towards(v, v_cmd, cfg.drive_accel_mps2 * dt)
        delta = _towards(delta, target_delta, cfg.steer_rate_rps * dt)
        vm = 0.5 * (v0 + v)      # the step's mean speed: exact stopping distances under braking
        x += vm * math.cos(yaw) * dt
        y += vm * math.sin(yaw) * dt
        yaw += vm * math.tan(delta) / fp.WHEELBASE_M * dt
        out[k] = x, y, yaw, v, delta
    return out


def _clearances(states: np.ndarray, rows: np.ndarray, lot: LotBounds, cfg: ShieldConfig,
                fp: Footprint) -> np.ndarray:
    walls = wall_clearance(fp, states[:, 0], states[:, 1], states[:, 2], lot) - cfg.wall_margin_m
    if len(rows) == 0:
        return walls
    t = np.arange(len(states)) * cfg.dt_s
    c = fp.circles_world(states[:, 0], states[:, 1], states[:, 2])        # (S, n, 2)
    worst = np.empty(len(states))
    for k in range(len(states)):
        moved = rows.copy()
        moved[:, 0:2] += t[k] * rows[:, 6:8]
        worst[k] = box_distance(c[k, :, 0], c[k, :, 1], moved).min() - fp.circle_radius_m - cfg.clearance_m
    return np.minimum(walls, worst)


def check_command(ego, command: Command, boxes, lot: LotBounds, cfg: ShieldConfig = ShieldConfig(),
                  fp: Footprint = Footprint()) -> ShieldVerdict:
    """Is ``command``, held for ``horizon_s``, safe from ``ego`` among ``boxes`` in ``lot``?

    Safe means every rolled-out pose keeps ``clearance_m`` from the boxes and stays in the lot,
    or, where the car already is that close, gets no closer than it is now (so a car parked
    tight between its neighbours may still creep out of the slot)."""
    if not all(math.isfinite(float(e)) for e in ego[:4]):
        return ShieldVerdict(False, -math.inf, -math.inf)
    rows = boxes if isinstance(boxes, np.ndarray) else boxes_to_rows(list(boxes))
    c = _clearances(rollout(ego, command, cfg, fp), rows, lot, cfg, fp)
    start, worst = float(c[0]), float(c[1:].min())
    return ShieldVerdict(worst >= min(0.0, start) - 1e-4, worst, start)
