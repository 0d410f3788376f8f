"""CO-only parking in the twin, as a user runs it: a router, one `icoil drive --mode co`
process and one `icoil twin --episodes N --lockstep` process (measured compute latency),
started by icoil.evaluation.runner exactly as `icoil bench` starts them.

    python benchmarks/bench_co_parking.py [--levels easy normal] [--episodes 50] [--seed 1000]
                                          [--boxes ground-truth|perception]

Prints the machine, then per level: episodes, success rate, collisions, timeouts, parking
time mean/max/min over successes, and the CO solve time from the controller's log.
Evaluation seeds start at 1000 by default; tuning uses seeds below 1000.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time


def run_level(level: str, episodes: int, seed: int, boxes: str) -> list[dict]:
    """One chunk through icoil.evaluation.runner: the same processes `icoil bench` starts."""
    from icoil.evaluation.runner import ChunkTask, run_chunk

    r = run_chunk(ChunkTask(method="co", level=level, seeds=tuple(range(seed, seed + episodes)), boxes=boxes))
    if r.error:
        raise RuntimeError(r.error)
    return r.records


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["easy", "normal"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--boxes", default="ground-truth", choices=("ground-truth", "perception"))
    args = ap.parse_args()
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"cpus {os.cpu_count()} | python {platform.python_version()}")
    print(f"CO-only, boxes from {args.boxes}, seeds {args.seed}..{args.seed + args.episodes - 1}")
    print(f"{'level':<8} {'episodes':>8} {'success':>8} {'collisions':>10} {'timeouts':>8} "
          f"{'time mean':>9} {'max':>6} {'min':>6}  wall")
    for level in args.levels:
        t0 = time.perf_counter()
        recs = run_level(level, args.episodes, args.seed, args.boxes)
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
