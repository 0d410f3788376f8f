"""``icoil bench``: the paper's evaluation. iCOIL, IL-only and CO-only on easy, normal and hard,
N seeds each, in parallel processes (or Ray tasks on a cluster), then ``table.md`` (the
paper's Table), ``results.json`` and ``sensitivity.png`` (the paper's Fig. 8).

Evaluation seeds start at 1000; tuning (``icoil calibrate``) and training (``icoil collect``)
use seeds below 1000, so no evaluation episode was ever seen by either.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from icoil.evaluation.runner import METHODS, ChunkResult, ChunkTask, run_chunk

LEVELS = ("easy", "normal", "hard")
EVAL_SEED0 = 1000
#: Binomial 95 % half-width 1.96 sqrt(p (1-p) / N) <= 3 % at p = 0.95 needs N >= 203.
DEFAULT_EPISODES = 205


def build_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args

    p = argparse.ArgumentParser(prog="icoil bench", description=main.__doc__)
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
    add_log_args(p)
    return p


def plan_tasks(args) -> tuple[list[ChunkTask], list[ChunkTask]]:
    n = args.episodes or (4 if args.quick else DEFAULT_EPISODES)
    seeds = list(range(args.seed, args.seed + n))
    rec = getattr(args, "record_failures", None)
    main_tasks = [ChunkTask(method=m, level=lv, seeds=tuple(seeds[i:i + args.chunk]), boxes=args.boxes,
                            record_dir=str(Path(rec).resolve()) if rec else None)
                  for m in args.methods for lv in args.levels for i in range(0, n, args.chunk)]
    sens: list[ChunkTask] = []
    if not args.no_sensitivity and "icoil" in args.methods:
        counts = (0, 3, 6) if args.quick else (0, 1, 2, 3, 4, 5, 6)
        per = 1 if args.quick else 5
        for start in ("close", "remote", "random"):
            for k in counts:
                sens.append(ChunkTask(method="icoil", level="sensitivity", start=start, n_obstacles=k,
                                      seeds=tuple(range(args.seed, args.seed + per)), boxes=args.boxes))
    tasks = main_tasks + sens
    tasks = [replace(t, domain_id=1 + i % 200) for i, t in enumerate(tasks)]  # one ROS domain per task
    return tasks[: len(main_tasks)], tasks[len(main_tasks):]


def execute(tasks: list[ChunkTask], workers: int, cluster: str | None, progress) -> list[ChunkResult]:
    results: list[ChunkResult] = []
    if cluster:
        import ray

        ray.init(address=None if cluster == "local" else cluster, ignore_reinit_error=True,
                 log_to_driver=False, include_dashboard=False)
        try:
            remote = ray.remote(num_cpus=1)(run_chunk)
            pending = {remote.remote(t): t for t in tasks}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    pending.pop(ref)
                    r = ray.get(ref)
                    results.append(r)
                    progress(r)
        finally:
            ray.shutdown()
        return results
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_chunk, t) for t in tasks]
        for f in as_completed(futures):
            r = f.result()
            results.append(r)
            progress(r)
    return results


def aggregate(results: list[ChunkResult]) -> dict:
    """results.json: {method: {level: {episodes, success_rate, collisions, timeouts,
    parking_time_s: {mean, max, min}, il_hz, co_hz, mode_share}}}"""
    cells: dict = {}
    for r in results:
        t = r.task
        if t["level"] == "sensitivity":
            continue
        c = cells.setdefault(t["method"], {}).setdefault(t["level"], {"records": [], "stats": [], "errors": []})
        c["records"] += r.records
        c["stats"] += r.stats
        if r.error:
            c["errors"].append(r.error.splitlines()[0])
    out: dict = {}
    for method, levels in cells.items():
        for level, c in levels.items():
            recs = c["records"]
            ok = [x["parking_time_s"] for x in recs if x["outcome"] == "success"]
            il = [s["il_mean_s"] for s in c["stats"] if s.get("il_mean_s")]
            co = [s["co_mean_s"] for s in c["stats"] if s.get("co_mean_s")]
            share = [s["mode_share"] for s in c["stats"]]
            n = len(recs)
            out.setdefault(method, {})[level] = {
                "episodes": n,
                "success_rate": len(ok) / n if n else None,
                "collisions": sum(x["outcome"] == "collision" for x in recs),
                "timeouts": sum(x["outcome"] == "timeout" for x in recs),
                "parking_time_s": {"mean": sum(ok) / len(ok), "max": max(ok), "min": min(ok)} if ok
                else {"mean": None, "max": None, "min": None},
                "il_hz": 1.0 / (sum(il) / len(il)) if il else None,
                "co_hz": 1.0 / (sum(co) / len(co)) if co else None,
                "mode_share": {k: sum(s[k] for s in share) / len(share) for k in ("il", "co")} if share else None,
                "failed_seeds": sorted(x["seed"] for x in recs if x["outcome"] != "success"),
                "errors": c["errors"],
            }
    return out


def table_md(res: dict, meta: dict) -> str:
    f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
    lines = [f"# Evaluation ({meta['boxes']} boxes, seeds from {meta['seed']}, {meta['machine']})", ""]
    for level in LEVELS:
        rows = [(m, res[m][level]) for m in METHODS if m in res and level in res[m]]
        if not rows:
            continue
        lines += [f"## {level.capitalize()} task", "",
                  "| method | average (s) | max (s) | min (s) | success ratio | collisions | timeouts | "
                  "episodes | IL share | IL Hz | CO Hz |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, c in rows:
            pt, ms = c["parking_time_s"], c["mode_share"] or {}
            lines.append(f"| {m} | {f(pt['mean'], '.2f')} | {f(pt['max'], '.2f')} | {f(pt['min'], '.2f')} | "
                         f"{f(c['success_rate'], '.0%')} | {c['collisions']} | {c['timeouts']} | {c['episodes']} | "
                         f"{f(ms.get('il'), '.0%')} | {f(c['il_hz'], '.0f')} | {f(c['co_hz'], '.0f')} |")
        lines.append("")
    lines.append("Parking time is sim seconds over successful episodes. The paper (CARLA, full-size car): "
                 "iCOIL 94/91/92 %, IL 72/36/33 % on easy/normal/hard; IL 75 Hz, CO 18 Hz.")
    return "\n".join(lines) + "\n"


def plot_sensitivity(results: list[ChunkResult], out_png: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict = {}
    for r in results:
        t = r.task
        if t["level"] != "sensitivity":
            continue
        ok = [x["parking_time_s"] for x in r.records if x["outcome"] == "success"]
        series.setdefault(t["start"], []).append((t["n_obstacles"], ok, len(r.records)))
    fig, ax = plt.subplots(figsize=(6, 4))
    summary = {}
    for start, pts in sorted(series.items()):
        pts.sort()
        xs = [p[0] for p in pts if p[1]]
        ys = [sum(p[1]) / len(p[1]) for p in pts if p[1]]
        err = [(max(p[1]) - min(p[1])) / 2 for p in pts if p[1]]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=f"{start} start")
        summary[start] = [{"n_obstacles": p[0], "episodes": p[2], "successes": len(p[1]),
                           "parking_time_mean_s": sum(p[1]) / len(p[1]) if p[1] else None} for p in pts]
    ax.set_xlabel("number of parked-car obstacles")
    ax.set_ylabel("parking time (s)")
    ax.set_title("iCOIL parking time vs obstacles (Fig. 8)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return summary


def main(argv: list[str] | None = None) -> int:
    """Evaluate iCOIL, IL-only and CO-only on easy, normal and hard (the paper's Table and Fig. 8)."""
    args = build_parser().parse_args(argv)
    from keyspace.cli import setup_logging
    from tqdm import tqdm

    setup_logging(args)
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
            "cluster": args.cluster, "workers": args.workers}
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


if __name__ == "__main__":
    sys.exit(main())
