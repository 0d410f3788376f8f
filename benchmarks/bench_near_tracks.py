"""Parked-car tracks near the car, replayed from recordings: the detector and the tracker re-run
on a recording's camera frames (the twin's rig), scored against its ground-truth boxes.

For every true parked car within ``--near`` m of the ego footprint centre, in the frames where the
car moves (standing frames repeat one view), the nearest parked-car track is *bad* when it is
more than 4 cm or 15 deg off, or missing. This is the error that stopped cars beside the goal's
neighbour (docs/perception.md, "Established parked cars"); recordings come from
``icoil bench --record-failures DIR`` or ``icoil demo``.

    .venv/bin/python benchmarks/bench_near_tracks.py REC.mcap [REC.mcap ...] [--near 0.8]
        [--variant NAME:key=value,key=value ...]

``base`` is the default TrackerConfig; each ``--variant`` (repeatable) adds one with those
fields overridden (``old:static_confirm_hits=1000000000`` is the tracker before established
parked cars), scored on the same recordings.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).parent))
from bench_perception import rig_of  # noqa: E402

from icoil.perception.calibration import Pose2D  # noqa: E402
from icoil.perception.detector import ObstacleDetector  # noqa: E402
from icoil.perception.tracker import Tracker, TrackerConfig  # noqa: E402
from replay.overrides import apply_overrides  # noqa: E402


def _stamp(h) -> int:
    return h.stamp.sec * 10**9 + h.stamp.nanosec


def load(path: str, ns: str = "/twin") -> list[dict]:
    """Frames with all four cameras, the ego pose and the true parked-car boxes, by stamp."""
    frames: dict[int, dict] = defaultdict(dict)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, m in reader.iter_decoded_messages():
            t = ch.topic
            if t.startswith(f"{ns}/camera/") and t.endswith("image_raw"):
                frames[_stamp(m.header)][t.split("/")[3]] = np.frombuffer(
                    bytes(m.data), np.uint8).reshape(m.height, m.width, 3)
            elif t == f"{ns}/odom":
                p = m.pose.pose
                frames[_stamp(m.header)]["_ego"] = (p.position.x, p.position.y,
                                                   2 * math.atan2(p.orientation.z, p.orientation.w))
            elif t == f"{ns}/ground_truth/detections":
                frames[_stamp(m.header)]["_gt"] = [
                    (d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.theta)
                    for d in m.detections if d.results and d.results[0].hypothesis.class_id == "parked_car"]
    out = []
    for k in sorted(frames):
        fr = frames[k]
        cams = {c: v for c, v in fr.items() if not c.startswith("_")}
        if "_ego" in fr and len(cams) == 4:
            out.append({"stamp": k, "cams": cams, "ego": fr["_ego"], "gt": fr.get("_gt", [])})
    return out


def score(frames: list[dict], rig, cfg: TrackerConfig, near_m: float) -> tuple[int, int, float]:
    """(car-frames scored, bad ones, median centre error m)."""
    det, trk = ObstacleDetector(rig), Tracker(cfg)
    n = bad = 0
    errs, prev = [], None
    for fr in frames:
        tracks = trk.update(fr["stamp"], det.detect(fr["cams"], Pose2D(*fr["ego"]), trk.predict(fr["stamp"])))
        ex, ey, eyaw = fr["ego"]
        standing = prev is not None and math.hypot(ex - prev[0], ey - prev[1]) < 1e-3
        prev = (ex, ey)
        if standing:
            continue
        cx, cy = ex + cfg.ego_centre_x_m * math.cos(eyaw), ey + cfg.ego_centre_x_m * math.sin(eyaw)
        cars = [t for t in tracks if t.class_id == "parked_car"]
        for gx, gy, gyaw in fr["gt"]:
            if math.hypot(gx - cx, gy - cy) > near_m:
                continue
            n += 1
            if not cars:
                bad += 1
                continue
            t = min(cars, key=lambda t: math.hypot(t.x_m - gx, t.y_m - gy))
            e = math.hypot(t.x_m - gx, t.y_m - gy)
            errs.append(e)
            bad += e > 0.04 or abs(math.remainder(t.yaw_rad - gyaw, math.pi)) > math.radians(15)
    return n, bad, float(np.median(errs)) if errs else math.nan


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recordings", nargs="+")
    p.add_argument("--near", type=float, default=0.8, help="m from the footprint centre (default 0.8)")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:key=value,...")
    p.add_argument("--ns", default="/twin")
    args = p.parse_args(argv)
    from tqdm import tqdm

    from twin.config import TwinConfig
    from twin.scenarios import make_scenario
    from twin.sim import TwinSim

    variants = {"base": TrackerConfig()}
    for v in args.variant:
        name, _, sets = v.partition(":")
        variants[name] = apply_overrides(TrackerConfig(), [s for s in sets.split(",") if s])
    with TwinSim(TwinConfig()) as sim:  # the twin's rig (the recordings carry the same cameras)
        sim.reset(make_scenario("easy", 0))
        rig = rig_of(sim.render())
    totals = {name: [0, 0] for name in variants}
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; near {args.near} m")
    for path in tqdm(args.recordings, unit="recording", file=sys.stderr):
        frames = load(path, args.ns)
        for name, cfg in variants.items():
            n, bad, med = score(frames, rig, cfg, args.near)
            totals[name][0] += n
            totals[name][1] += bad
            print(f"{Path(path).name:28s} {name:12s} car-frames {n:5d}  bad {bad:5d}  median {100 * med:5.2f} cm")
    for name, (n, bad) in totals.items():
        print(f"total {name:12s} bad {bad} / {n} ({bad / max(n, 1):.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
