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

    .venv/bin/python benchmarks/bench_perception.py [--frames 1000] [--levels easy normal hard] [--seed 0]
        [--reference DIR] [--camera-size WxH]

``--reference DIR``: DIR holds another version of the package (``DIR/__init__.py``,
``detector.py``, ...; e.g. the committed one: ``mkdir -p /tmp/ref && git archive HEAD
icoil/perception | tar -x -C /tmp/ref`` then ``--reference /tmp/ref/icoil/perception``). Its
detector and tracker run on the same frames, frame by frame alternating which goes first, so
both see the same load; both get scored and timed. ``--camera-size 320x240``: the cameras
rendered at another size than the twin's 160 x 120 (what the detector would score with the
car's larger images; docs/perception.md, session 12).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import os
import sys
import platform
import time

import numpy as np

from icoil.perception import calibration as this_calibration
from icoil.perception import detector as this_detector
from icoil.perception import tracker as this_tracker
from icoil.perception.bev import BevTransformer
from icoil.perception.calibration import CameraCalibration, Pose2D, RigCalibration
from icoil.perception.metrics import match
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
        # within 2 m, per class: object-frames and misses by cause (the nearest same-class box:
        # none within 0.3 m / heading off by more than 20 deg / centre off, IoU < 0.5)
        self.near_n: dict[str, int] = {}
        self.miss: dict[tuple[str, str], int] = {}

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
            same = [b for b, c in zip(boxes, classes) if c == g.kind]
            b = min(same, key=lambda b: math.hypot(g.x_m - b[0], g.y_m - b[1]), default=None)
            e = math.inf if b is None else math.hypot(g.x_m - b[0], g.y_m - b[1])
            if e <= 0.5:
                (self.err_near if near_t[i] else self.err_all).append(e)
            if not near_t[i]:
                continue
            self.near_n[g.kind] = self.near_n.get(g.kind, 0) + 1
            if i in mt:
                continue
            if e > 0.3:
                cause = "not found"
            elif g.kind != "pedestrian" and abs(math.remainder(b[2] - g.yaw_rad, math.pi)) > math.radians(20):
                cause = "heading"
            else:
                cause = "centre"
            self.miss[(g.kind, cause)] = self.miss.get((g.kind, cause), 0) + 1

    def line(self, name: str) -> str:
        p = lambda a, b: a / (a + b) if a + b else float("nan")  # noqa: E731
        e = np.array(self.err_near) * 100
        return (f"  {name:9s} within 2 m: precision {p(self.tp_near, self.fp_near):.3f} recall "
                f"{p(self.tp_near, self.fn_near):.3f} (n={self.tp_near + self.fn_near}) centre error median "
                f"{np.median(e) if len(e) else float('nan'):.1f} cm p95 {np.percentile(e, 95) if len(e) else float('nan'):.1f} cm"
                f" | all visible: precision {p(self.tp, self.fp):.3f} recall {p(self.tp, self.fn):.3f} (n={self.tp + self.fn})")

    def misses(self) -> str:
        """Recall within 2 m per class and what the misses were."""
        parts = []
        for kind, n in sorted(self.near_n.items()):
            m = {c: v for (k, c), v in self.miss.items() if k == kind}
            causes = ", ".join(f"{c} {v}" for c, v in sorted(m.items())) or "none"
            parts.append(f"{kind} recall {1 - sum(m.values()) / n:.3f} (n={n}; missed: {causes})")
        return "            per class within 2 m: " + " | ".join(parts)


def load_reference(path: str):
    """The package in ``path`` imported as ``perception_reference`` (its calibration,
    detector and tracker modules), or None."""
    init = os.path.join(path, "__init__.py")
    if not os.path.exists(init):
        raise SystemExit(f"--reference {path}: no __init__.py there")
    spec = importlib.util.spec_from_file_location("perception_reference", init, submodule_search_locations=[path])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules["perception_reference"] = pkg
    spec.loader.exec_module(pkg)
    return tuple(importlib.import_module(f"perception_reference.{m}") for m in ("calibration", "detector", "tracker"))


class Pipeline:
    """One version's h (detector + tracker) with its scores and timings."""

    def __init__(self, modules=None) -> None:
        self.cal, self.det_mod, self.trk_mod = modules or (this_calibration, this_detector, this_tracker)
        self.raw, self.tracked, self.t_h = Scores(), Scores(), []
        self.det = self.tracker = None

    def build(self, frames) -> None:
        rig = self.cal.RigCalibration(cameras=tuple(self.cal.CameraCalibration(
            name=n, width_px=f.width, height_px=f.height, K=f.K, T_base_cam=f.T_base_cam) for n, f in frames.items()))
        self.det = self.det_mod.ObstacleDetector(rig)

    def step(self, stamp: int, imgs, pose_xyyaw, pose, gt) -> float:
        p = self.cal.Pose2D(*pose_xyyaw)
        t1 = time.perf_counter()
        ds = self.det.detect(imgs, p, self.tracker.predict(stamp))  # as the node does
        tracks = self.tracker.update(stamp, ds)
        dt = time.perf_counter() - t1
        self.t_h.append(dt)
        self.raw.add(pose, gt, [(d.x_m, d.y_m, d.yaw_rad, d.length_m, d.width_m) for d in ds], [d.class_id for d in ds])
        self.tracked.add(pose, gt, [(t.x_m, t.y_m, t.yaw_rad, t.length_m, t.width_m) for t in tracks],
                         [t.class_id for t in tracks])
        return dt


def run_level(level: str, frames: int, episode_frames: int, seed0: int = 0, reference=None,
              camera_size: tuple[int, int] | None = None) -> dict:
    pipes = [Pipeline()] + ([Pipeline(reference)] if reference else [])
    t_g = []
    cfg = TwinConfig()
    if camera_size is not None:  # (the detector reads K and the size from the frames, as from camera_info)
        cfg = dataclasses.replace(cfg, cameras=dataclasses.replace(cfg.cameras, width_px=camera_size[0],
                                                                   height_px=camera_size[1]))
    n, seed = 0, seed0
    with TwinSim(cfg) as sim:
        bev_t = None
        while n < frames:
            sim.reset(make_scenario(level, seed))
            for p in pipes:  # one tracker per run, reset per episode as the node's is (ids go on)
                if p.tracker is None:
                    p.tracker = p.trk_mod.Tracker()
                p.tracker.reset()
            for k in range(episode_frames):
                if n >= frames:
                    break
                fr = sim.render()
                if bev_t is None:
                    bev_t = BevTransformer(rig_of(fr))
                    for p in pipes:
                        p.build(fr)
                e = sim.ego_state()
                pose = Pose2D(e.x_m, e.y_m, e.yaw_rad)
                imgs = {name: f.rgb for name, f in fr.items()}
                counts: dict[int, int] = {}
                for f in fr.values():
                    ids, c = np.unique(f.segmentation, return_counts=True)
                    for i, cc in zip(ids, c):
                        counts[int(i)] = counts.get(int(i), 0) + int(cc)
                gt = [g for g in sim.objects(include_walls=False) if counts.get(g.object_id, 0) >= MIN_PIXELS]
                t0 = time.perf_counter()
                bev_t.transform(imgs)
                t_g.append(time.perf_counter() - t0)
                for p in (pipes if n % 2 == 0 else pipes[::-1]):  # alternate which runs first
                    p.step(sim.sim_time_ns, imgs, (e.x_m, e.y_m, e.yaw_rad), pose, gt)
                n += 1
                sim.set_command(command(k, seed))
                if sim.step().outcome is not None:
                    break
            seed += 1
    return {"pipes": pipes, "g": np.array(t_g) * 1e3, "episodes": seed - seed0, "frames": n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames per level (default 1000: 20 episodes)")
    ap.add_argument("--episode-frames", type=int, default=50, help="frames per episode before the next seed")
    ap.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    ap.add_argument("--seed", type=int, default=0, help="first scenario seed (default 0; 100 = the held-out check)")
    ap.add_argument("--reference", default=None, help="folder of another version of icoil/perception to compare with")
    ap.add_argument("--camera-size", default=None, metavar="WxH",
                    help="render the cameras at this size instead of the twin's (160x120): what the detector "
                         "would score with other cameras (the BEV, and so the IL model, assume the default)")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.camera_size.lower().split("x")) if args.camera_size else None
    ref = load_reference(args.reference) if args.reference else None
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | {os.cpu_count()} cpus | "
          f"python {platform.python_version()} | load average at start {os.getloadavg()[0]:.2f}")
    for level in args.levels:
        r = run_level(level, args.frames, args.episode_frames, args.seed, ref, size)
        g = r["g"]
        print(f"{level}: {r['frames']} frames, {r['episodes']} episodes from seed {args.seed}"
              + (f", cameras {size[0]}x{size[1]}" if size else ""))
        for p, name in zip(r["pipes"], ("this version", f"reference {args.reference}")):
            h = np.array(p.t_h) * 1e3
            if ref:
                print(f" {name}:")
            print(p.raw.line("detector"))
            print(p.tracked.line("tracked"))
            print(p.tracked.misses())
            print(f"  latency g p50 {np.median(g):.2f} ms p99 {np.percentile(g, 99):.2f} ms | h p50 {np.median(h):.2f} ms "
                  f"p99 {np.percentile(h, 99):.2f} ms | g+h p50 {np.median(g + h):.2f} ms p99 {np.percentile(g + h, 99):.2f} ms")
        print(f"  load average (1 / 5 / 15 min) at the end: {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
