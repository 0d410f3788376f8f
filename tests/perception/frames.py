"""Frames rendered by the twin for the perception tests (tests may import twin)."""

from __future__ import annotations

import math

import numpy as np

from icoil.perception.calibration import CameraCalibration, Pose2D, RigCalibration
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from twin.vehicle import DriveCommand


def rig_of(frames) -> RigCalibration:
    return RigCalibration(cameras=tuple(CameraCalibration(name=n, width_px=f.width, height_px=f.height, K=f.K,
                                                          T_base_cam=f.T_base_cam) for n, f in frames.items()))


def pose_of(sim: TwinSim) -> Pose2D:
    e = sim.ego_state()
    return Pose2D(e.x_m, e.y_m, e.yaw_rad)


def drive_frames(sim: TwinSim, level: str, seed: int, n: int, every: int = 1, steer_amp: float = 0.4):
    """Yield (frames, pose, ground truth, pixel counts per object id) while driving a steering sweep."""
    sim.reset(make_scenario(level, seed))
    for k in range(n):
        if k % every == 0:
            fr = sim.render()
            counts: dict[int, int] = {}
            for f in fr.values():
                ids, c = np.unique(f.segmentation, return_counts=True)
                for i, cc in zip(ids, c):
                    counts[int(i)] = counts.get(int(i), 0) + int(cc)
            yield fr, pose_of(sim), sim.objects(include_walls=False), counts
        sim.set_command(DriveCommand(throttle=0.3, steer=steer_amp * math.sin(0.1 * k + seed)))
        if sim.step().outcome is not None:
            return
