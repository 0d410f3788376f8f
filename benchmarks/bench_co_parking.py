"""CO-only parking in the twin, as a user runs it: a router, one `icoil drive --mode co`
process and one `icoil twin --episodes N --lockstep` process (measured compute latency).

    python benchmarks/bench_co_parking.py [--levels easy normal] [--episodes 50] [--seed 1000]
                                          [--boxes ground-truth|perception] [--cameras]

Prints the machine, then per level: episodes, success rate, collisions, timeouts, parking
time mean/max/min over successes, and the CO solve time from the controller's log.
Evaluation seeds start at 1000 by default; tuning uses seeds below 1000.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def icoil(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", *args], **kw)


def run_level(level: str, episodes: int, seed: int, boxes: str, cameras: bool, out: Path) -> list[dict]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    router = icoil("router", "--listen", ep, stdout=subprocess.DEVNULL)
    procs = [router]
    try:
        time.sleep(1.0)
        if boxes == "perception":
            procs.append(icoil("perceive", "--ns", "/twin", "--connect", ep))
        procs.append(icoil("drive", "--mode", "co", "--boxes", boxes, "--connect", ep, stderr=subprocess.DEVNULL))
        time.sleep(1.0)
        rec = out / f"{level}.json"
        args = ["twin", "--level", level, "--seed", str(seed), "--episodes", str(episodes), "--lockstep",
                "--command-wait", "5", "--connect", ep, "--out", str(rec)]
        if not cameras and boxes != "perception":
            args.append("--no-cameras")
        twin = icoil(*args, stderr=subprocess.DEVNULL)
        twin.wait()
        data = json.loads(rec.read_text())
        return data if isinstance(data, list) else [data]
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["easy", "normal"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--boxes", default="ground-truth", choices=("ground-truth", "perception"))
    ap.add_argument("--cameras", action="store_true", help="render the cameras too (slower)")
    ap.add_argument("--out", help="folder for the episode records (default: a temporary one)")
    args = ap.parse_args()
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"cpus {os.cpu_count()} | python {platform.python_version()}")
    out = Path(args.out or tempfile.mkdtemp(prefix="co_parking_"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"CO-only, boxes from {args.boxes}, seeds {args.seed}..{args.seed + args.episodes - 1}, records in {out}")
    print(f"{'level':<8} {'episodes':>8} {'success':>8} {'collisions':>10} {'timeouts':>8} "
          f"{'time mean':>9} {'max':>6} {'min':>6}  wall")
    for level in args.levels:
        t0 = time.perf_counter()
        recs = run_level(level, args.episodes, args.seed, args.boxes, args.cameras, out)
        wall = time.perf_counter() - t0
        ok = [r["parking_time_s"] for r in recs if r["outcome"] == "success"]
        col = sum(r["outcome"] == "collision" for r in recs)
        tout = sum(r["outcome"] == "timeout" for r in recs)
        stats = (f"{statistics.mean(ok):9.2f} {max(ok):6.2f} {min(ok):6.2f}" if ok else f"{'-':>9} {'-':>6} {'-':>6}")
        print(f"{level:<8} {len(recs):>8} {len(ok) / len(recs):>8.0%} {col:>10} {tout:>8} {stats}  {wall:.0f} s")
        for r in recs:
            if r["outcome"] != "success":
                print(f"    seed {r['seed']}: {r['outcome']} {r['collisions']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
