"""``icoil bench`` and ``icoil calibrate``: the evaluation commands (parsing, progress, tables on
the terminal); the work is in :mod:`icoil.evaluation.bench` and :mod:`icoil.evaluation.calibrate`."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from icoil.evaluation.bench import (DEFAULT_EPISODES, EVAL_SEED0, LEVELS, aggregate, execute,
                                    plan_tasks, plot_sensitivity, table_md)
from icoil.evaluation.calibrate import PREFERENCES, VALIDATION_SEED0, calibrate
from icoil.evaluation.runner import METHODS, ChunkResult
from icoil.icoil_policy import DEFAULT_HSA_CONFIG


def build_bench_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args

    from icoil.cli import add_timing_args
    p = argparse.ArgumentParser(prog="icoil bench", description=bench_main.__doc__)
    p.add_argument("--quick", action="store_true", help="a few episodes per cell (CI): 4 seeds, small sensitivity")
    p.add_argument("--episodes", type=int, help=f"seeds per method and level (default {DEFAULT_EPISODES}: "
                                                 "a +-3 %% interval at 95 %% success)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--levels", nargs="+", default=list(LEVELS), choices=LEVELS)
    p.add_argument("--boxes", default="perception", choices=("perception", "ground-truth"),
                   help="CO's boxes (default: the full perception path)")
    p.add_argument("--seed", type=int, default=EVAL_SEED0, help="first evaluation seed (default 1000)")
    p.add_argument("--chunk", type=int, default=5, help="episodes per task (default 5)")
    p.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                   help="parallel tasks on this machine (default: half the cores)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run the tasks on Ray: HOST:PORT (a cluster's GCS address, from a cluster node), "
                        "ray://HOST:PORT (Ray Client, from outside), or 'local' for a Ray instance started here")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the Fig. 8 sweep")
    p.add_argument("--record-failures", metavar="DIR",
                   help="record every episode (all topics) and keep the MCAP of each one that does not "
                        "park as DIR/<method>_<level>_<seed>.mcap, for `icoil resim` / `icoil play` "
                        "(on a cluster: on the node that ran it)")
    p.add_argument("--out", default="out/bench", help="output folder (default out/bench)")
    add_timing_args(p)
    add_log_args(p)
    return p


def bench_main(argv: list[str] | None = None) -> int:
    """Evaluate iCOIL, IL-only and CO-only on easy, normal and hard (the paper's Table and Fig. 8)."""
    args = build_bench_parser().parse_args(argv)
    from keyspace.cli import setup_logging
    from tqdm import tqdm

    setup_logging(args)
    from icoil.cli import answer_deadline, timing_drive_args
    answer_deadline(args.answer_deadline)  # (checked here, not in every worker)
    import platform
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    main_tasks, sens_tasks = plan_tasks(args)
    tasks = main_tasks + sens_tasks
    total = sum(len(t.seeds) for t in tasks)
    where = f"Ray at {args.cluster}" if args.cluster else f"{args.workers} local worker(s)"
    print(f"icoil bench: {len(tasks)} tasks, {total} episodes on {where}; results in {out}")
    bar = tqdm(total=total, unit="episode", file=sys.stderr, mininterval=1.0)
    failures = []

    def progress(r: ChunkResult) -> None:
        bar.update(len(r.task["seeds"]))
        ok = sum(x["outcome"] == "success" for x in r.records)
        bar.set_postfix_str(f"{r.task['method']}/{r.task['level']}: {ok}/{len(r.records)}")
        if r.error:
            failures.append(r.error)

    t0 = time.perf_counter()
    results = execute(tasks, args.workers, args.cluster, progress)
    bar.close()
    meta = {"boxes": args.boxes, "seed": args.seed, "wall_s": time.perf_counter() - t0,
            "machine": f"{platform.machine()}, {os.cpu_count()} cpus, Python {platform.python_version()}",
            "cluster": args.cluster, "workers": args.workers, "drive_args": list(timing_drive_args(args))}
    res = aggregate(results)
    sensitivity = plot_sensitivity(results, out / "sensitivity.png") if sens_tasks else {}
    (out / "results.json").write_text(json.dumps(res, indent=2))
    (out / "sensitivity.json").write_text(json.dumps(sensitivity, indent=2))
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    with open(out / "episodes.jsonl", "w") as f:   # every episode's twin record, to dig into failures
        for r in results:
            for rec in r.records:
                f.write(json.dumps({"method": r.task["method"], "task_level": r.task["level"], **rec}) + "\n")
    (out / "table.md").write_text(table_md(res, meta))
    print(table_md(res, meta))
    for e in failures:
        print(f"task error: {e.splitlines()[0]}", file=sys.stderr)
    print(f"wrote table.md, results.json, episodes.jsonl, sensitivity.png in {out} ({meta['wall_s']:.0f} s)")
    return 1 if failures else 0


def calibrate_main(argv: list[str] | None = None) -> int:
    """Sweep HSA's lambda and T on validation seeds; write the best to the config."""
    from keyspace.cli import add_log_args, setup_logging

    p = argparse.ArgumentParser(prog="icoil calibrate", description=calibrate_main.__doc__)
    p.add_argument("--lambdas", type=float, nargs="+", default=[0.01, 0.05, 0.2, 1.0])
    p.add_argument("--windows", type=int, nargs="+", default=[20], help="T values (frames)")
    p.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    p.add_argument("--episodes", type=int, default=6, help="validation seeds per level and candidate")
    p.add_argument("--seed", type=int, default=VALIDATION_SEED0)
    p.add_argument("--boxes", default="perception", choices=("perception", "ground-truth"))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--cluster", metavar="ADDRESS")
    p.add_argument("--prefer", default="il-share", choices=PREFERENCES,
                   help="after success and collisions, rank the IL share before the parking time (default) "
                        "or the parking time first")
    p.add_argument("--config", default=str(DEFAULT_HSA_CONFIG), help="where to write the [hsa] values")
    p.add_argument("--out", default="out/calibrate", help="folder for the sweep results")
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    if args.seed + args.episodes > 1000:
        print("icoil calibrate: validation seeds must stay below 1000 (evaluation seeds)", file=sys.stderr)
        return 2
    from tqdm import tqdm

    bar = tqdm(total=len(args.lambdas) * len(args.windows) * len(args.levels) * args.episodes,
               unit="episode", file=sys.stderr, mininterval=1.0)
    sweep, best = calibrate(args.lambdas, args.windows, args.levels, args.episodes, args.seed, args.boxes,
                            args.workers, args.cluster, Path(args.config), Path(args.out),
                            lambda r: bar.update(len(r.task["seeds"])), prefer=args.prefer,
                            command=" ".join(["icoil calibrate", *(sys.argv[1:] if argv is None else argv)]))
    bar.close()
    print(f"{'lambda':>8} {'T':>4} {'success':>8} {'collisions':>10} {'time':>7} {'IL share':>8}")
    for s in sweep:
        t = f"{s['parking_time_mean_s']:.2f}" if s["parking_time_mean_s"] else "-"
        print(f"{s['lambda_']:>8} {s['window_frames']:>4} {s['success_rate']:>8.0%} {s['collisions']:>10} {t:>7} "
              f"{(s['il_share'] or 0):>8.0%}")
    print(f"best: lambda {best['lambda_']}, T {best['window_frames']} -> written to {args.config}")
    return 0
