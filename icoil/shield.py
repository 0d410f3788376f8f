"""A safety check on IL's command, for iCOIL (not in the paper; docs/hsa.md says why).

HSA hands IL the frames where IL is confident relative to the scene's complexity. Confidence is
not safety: a confident IL command can still drive the car into a box that perception sees.
Before an IL command is executed it is rolled out for ``horizon_s`` on the project's shared
powertrain model, :class:`vehicle_bridge.plant.KinematicPlant` (the one the ECU emulator drives:
target speed throttle x 1 m/s, 1.5 m/s^2 drive, 3 m/s^2 brake and gear change, 0.5 m/s^2 coast,
steering servo 4 rad/s, the kinematic bicycle integrated over arcs); if the covering circles come
closer than ``clearance_m`` to any box (moved at its velocity) or a footprint corner leaves the
lot, and the car would be closer than it is now, CO's command is executed instead. Pure: data
in, verdict out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from icoil.co.geometry import Footprint, LotBounds, boxes_to_rows, moving_footprint_clearance, wall_clearance
from icoil.co.lowlevel import Command
from vehicle_bridge.ecu_safety import Actuation
from vehicle_bridge.plant import KinematicPlant, PowertrainConfig

__all__ = ["ShieldConfig", "ShieldVerdict", "rollout", "check_command"]


@dataclass(frozen=True, kw_only=True)
class ShieldConfig:
    """Rollout length, step and margins (s, m); the car's powertrain constants."""

    horizon_s: float = 1.0
    dt_s: float = 0.05
    clearance_m: float = 0.02
    wall_margin_m: float = 0.0
    powertrain: PowertrainConfig = field(default_factory=PowertrainConfig)

    def __post_init__(self) -> None:
        if not (self.horizon_s > 0 and self.dt_s > 0 and self.clearance_m >= 0):
            raise ValueError(f"bad shield config: {self}")


@dataclass(frozen=True)
class ShieldVerdict:
    safe: bool
    clearance_m: float      # worst clearance along the rollout (boxes and walls), m
    start_clearance_m: float


def rollout(ego, command: Command, cfg: ShieldConfig = ShieldConfig()) -> np.ndarray:
    """(S + 1, 5) states (x, y, yaw, v, delta) from ``ego`` under a constant ``command``."""
    pt = cfg.powertrain
    x, y, yaw, v = (float(e) for e in ego[:4])
    steer = -float(np.clip(command.steer, -1, 1)) * pt.MAX_STEER_RAD
    delta = float(ego[4]) if len(ego) > 4 and ego[4] is not None else steer
    plant = KinematicPlant(pt, x_m=x, y_m=y, yaw_rad=yaw, speed_mps=v, steer_rad=delta)
    act = Actuation(throttle=float(np.clip(command.throttle, 0, 1)), brake=float(np.clip(command.brake, 0, 1)),
                    steer_rad=steer, reverse=bool(command.reverse), hand_brake=bool(command.hand_brake))
    n = max(1, int(round(cfg.horizon_s / cfg.dt_s)))
    out = np.empty((n + 1, 5))
    out[0] = x, y, yaw, v, delta
    for k in range(1, n + 1):
        plant.step(cfg.dt_s, act)
        st = plant.state()
        out[k] = st.x_m, st.y_m, st.yaw_rad, st.speed_mps, st.steer_rad
    return out


def check_command(ego, command: Command, boxes, lot: LotBounds, cfg: ShieldConfig = ShieldConfig(),
                  fp: Footprint = Footprint()) -> ShieldVerdict:
    """Is ``command``, held for ``horizon_s``, safe from ``ego`` among ``boxes`` in ``lot``?

    Safe means every rolled-out pose keeps ``clearance_m`` from the boxes and stays in the lot,
    or, where the car already is that close, gets no closer than it is now (so a car parked
    tight between its neighbours may still creep out of the slot)."""
    if not all(math.isfinite(float(e)) for e in ego[:4]):
        return ShieldVerdict(False, -math.inf, -math.inf)
    rows = boxes if isinstance(boxes, np.ndarray) else boxes_to_rows(list(boxes))
    s = rollout(ego, command, cfg)
    t = np.arange(len(s)) * cfg.dt_s
    c = np.minimum(wall_clearance(fp, s[:, 0], s[:, 1], s[:, 2], lot) - cfg.wall_margin_m,
                   moving_footprint_clearance(fp, s[:, 0], s[:, 1], s[:, 2], t, rows) - cfg.clearance_m)
    start, worst = float(c[0]), float(c[1:].min())
    return ShieldVerdict(worst >= min(0.0, start) - 1e-4, worst, start)
