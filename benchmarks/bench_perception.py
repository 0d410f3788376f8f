"""Scores the perception pipeline (g: BEV, h: detector + tracker) against the twin's ground truth.

Per level (easy, normal, hard): episodes of scripted driving (constant throttle with slowly
varying steering, a reverse leg), the four cameras rendered every frame. Scored on objects
visible in at least one camera (>= 20 segmentation pixels), within 2 m of the car = object
centre at most 2 m from the ego footprint rectangle:
- precision / recall at oriented BEV IoU >= 0.5 (same class, one-to-one),
- centre error (cm, median / p95) of each object to the nearest same-class box within 0.5 m,
for the raw per-frame detections (h) and for the tracker's output (what the node publishes).
h gets the tracker's predictions as hints, as the node runs it. Latency of g (BEV) and h
(prediction + detection + tracking) per frame, p50 / p99, and the load average (the machine
is shared: latency figures depend on it).

    .venv/bin/python benchmarks/bench_perception.py [--frames 200] [--levels easy normal hard] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from icoil.perception.bev import BevTransformer
from icoil.perception.calibration import CameraCalibration, Pose2D, RigCalibration
from icoil.perception.detector import ObstacleDetector
from icoil.perception.metrics import match
from icoil.perception.tracker import Tracker
from twin.config import TwinConfig
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from twin.vehicle import DriveCommand

NEAR_M = 2.0
MIN_PIXELS = 20
FOOT = (-0.05, 0.41, 0.145)  # ego footprint in base_link: x_min, x_max, half width


def rig_of(frames) -> RigCalibration:
    return RigCalibration(cameras=tuple(CameraCalibration(name=n, width_px=f.width, height_px=f.height, K=f.K,
                                                          T_base_cam=f.T_base_cam) for n, f in frames.items()))


def gap_to_ego(pose: Pose2D, x: float, y: float) -> float:
    lx, ly = pose.to_local(np.array([[x, y]]))[0]
    dx = max(FOOT[0] - lx, 0.0, lx - FOOT[1])
    dy = max(abs(ly) - FOOT[2], 0.0)
    return math.hypot(dx, dy)


def command(k: int, seed: int) -> DriveCommand:
    """Scripted manoeuvres: forward with a slow steering sweep, then a reverse leg."""
    phase = (k // 40) % 3
    steer = 0.6 * math.sin(0.07 * k + seed)
    if phase == 2:
        return DriveCommand(throttle=0.3, steer=steer, reverse=True)
    return DriveCommand(throttle=0.35, steer=steer)


class Scores:
    def __init__(self) -> None:
        self.tp = self.fp = self.fn = 0
        self.tp_near = self.fp_near = self.fn_near = 0
        self.err_near: list[float] = []
        self.err_all: list[float] = []

    def add(self, pose, gt, boxes, classes):
        G = [(g.x_m, g.y_m, g.yaw_rad, g.length_m, g.width_m) for g in gt]
        ms = match(G, boxes, 0.5, [g.kind for g in gt], classes)
        mt = {m.truth for m in ms}
        md = {m.detection for m in ms}
        self.tp += len(ms)
        self.fn += len(G) - len(ms)
        self.fp += len(boxes) - len(ms)
        near_t = [gap_to_ego(pose, g.x_m, g.y_m) <= NEAR_M for g in gt]
        near_d = [gap_to_ego(pose, b[0], b[1]) <= NEAR_M for b in boxes]
        self.tp_near += sum(1 for m in ms if near_t[m.truth])
        self.fn_near += sum(1 for i, n in enumerate(near_t) if n and i not in mt)
        self.fp_near += sum(1 for j, n in enumerate(near_d) if n and j not in md)
        for i, g in enumerate(gt):
            d = [math.hypot(g.x_m - b[0], g.y_m - b[1]) for b, c in zip(boxes, classes) if c == g.kind]
            e = min(d, default=math.inf)
            if e <= 0.5:
                (self.err_near if near_t[i] else self.err_all).append(e)

    def line(self, name: str) -> str:
        p = lambda a, b: a / (a + b) if a + b else float("nan")  # noqa: E731
        e = np.array(self.err_near) * 100
        return (f"  {name:9s} within 2 m: precision {p(self.tp_near, self.fp_near):.3f} recall "
                f"{p(self.tp_near, self.fn_near):.3f} (n={self.tp_near + self.fn_near}) centre error median "
                f"{np.median(e) if len(e) else float('nan'):.1f} cm p95 {np.percentile(e, 95) if len(e) else float('nan'):.1f} cm"
                f" | all visible: precision {p(self.tp, self.fp):.3f} recall {p(self.tp, self.fn):.3f} (n={self.tp + self.fn})")


def run_level(level: str, frames: int, episode_frames: int, seed0: int = 0) -> dict:
    raw, tracked = Scores(), Scores()
    t_g, t_h = [], []
    cfg = TwinConfig()
    n, seed = 0, seed0
    with TwinSim(cfg) as sim:
        bev_t = det = None
        while n < frames:
            sim.reset(make_scenario(level, seed))
            tracker = Tracker()
            for k in range(episode_frames):
                if n >= frames:
                    break
                fr = sim.render()
                if det is None:
                    rig = rig_of(fr)
                    bev_t, det = BevTransformer(rig), ObstacleDetector(rig)
                e = sim.ego_state()
                pose = Pose2D(e.x_m, e.y_m, e.yaw_rad)
                imgs = {name: f.rgb for name, f in fr.items()}
                t0 = time.perf_counter()
                bev_t.transform(imgs)
                t1 = time.perf_counter()
                ds = det.detect(imgs, pose, tracker.predict(sim.sim_time_ns))  # as the node does
                tracks = tracker.update(sim.sim_time_ns, ds)
                t2 = time.perf_counter()
                t_g.append(t1 - t0)
                t_h.append(t2 - t1)
                counts: dict[int, int] = {}
                for f in fr.values():
                    ids, c = np.unique(f.segmentation, return_counts=True)
                    for i, cc in zip(ids, c):
                        counts[int(i)] = counts.get(int(i), 0) + int(cc)
                gt = [g for g in sim.objects(include_walls=False) if counts.get(g.object_id, 0) >= MIN_PIXELS]
                raw.add(pose, gt, [(d.x_m, d.y_m, d.yaw_rad, d.length_m, d.width_m) for d in ds], [d.class_id for d in ds])
                tracked.add(pose, gt, [(t.x_m, t.y_m, t.yaw_rad, t.length_m, t.width_m) for t in tracks],
                            [t.class_id for t in tracks])
                n += 1
                sim.set_command(command(k, seed))
                if sim.step().outcome is not None:
                    break
            seed += 1
    return {"raw": raw, "tracked": tracked, "g": np.array(t_g) * 1e3, "h": np.array(t_h) * 1e3, "episodes": seed - seed0,
            "frames": n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="frames per level (default 200)")
    ap.add_argument("--episode-frames", type=int, default=50, help="frames per episode before the next seed")
    ap.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    ap.add_argument("--seed", type=int, default=0, help="first scenario seed (default 0; 100 = the held-out check)")
    args = ap.parse_args()
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | {os.cpu_count()} cpus | "
          f"python {platform.python_version()} | load average at start {os.getloadavg()[0]:.2f}")
    for level in args.levels:
        r = run_level(level, args.frames, args.episode_frames, args.seed)
        g, h = r["g"], r["h"]
        print(f"{level}: {r['frames']} frames, {r['episodes']} episodes from seed {args.seed}")
        print(r["raw"].line("detector"))
        print(r["tracked"].line("tracked"))
        print(f"  load average (1 / 5 / 15 min) at the end: {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"  latency g p50 {np.median(g):.2f} ms p99 {np.percentile(g, 99):.2f} ms | h p50 {np.median(h):.2f} ms "
              f"p99 {np.percentile(h, 99):.2f} ms | g+h p50 {np.median(g + h):.2f} ms p99 {np.percentile(g + h, 99):.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
