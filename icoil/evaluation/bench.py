"""``icoil bench``: the paper's evaluation. iCOIL, IL-only and CO-only on easy, normal and hard,
N seeds each, in parallel processes (or Ray tasks on a cluster), then ``table.md`` (the
paper's Table), ``results.json`` and ``sensitivity.png`` (the paper's Fig. 8). The command
itself is :func:`icoil.evaluation.cli.bench_main`.

Evaluation seeds start at 1000; tuning (``icoil calibrate``) and training (``icoil collect``)
use seeds below 1000, so no evaluation episode was ever seen by either.
"""

from __future__ import annotations

import statistics
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from icoil.cli import timing_drive_args
from icoil.evaluation.runner import METHODS, ChunkResult, ChunkTask, run_chunk

LEVELS = ("easy", "normal", "hard")
EVAL_SEED0 = 1000
#: Binomial 95 % half-width 1.96 sqrt(p (1-p) / N) <= 3 % at p = 0.95 needs N >= 203.
DEFAULT_EPISODES = 205


def plan_tasks(args) -> tuple[list[ChunkTask], list[ChunkTask]]:
    n = args.episodes or (4 if args.quick else DEFAULT_EPISODES)
    seeds = list(range(args.seed, args.seed + n))
    rec = getattr(args, "record_failures", None)
    drive = tuple(timing_drive_args(args)) if hasattr(args, "answer_deadline") else ()
    main_tasks = [ChunkTask(method=m, level=lv, seeds=tuple(seeds[i:i + args.chunk]), boxes=args.boxes,
                            record_dir=str(Path(rec).resolve()) if rec else None, extra_drive_args=drive)
                  for m in args.methods for lv in args.levels for i in range(0, n, args.chunk)]
    sens: list[ChunkTask] = []
    if not args.no_sensitivity and "icoil" in args.methods:
        counts = (0, 3, 6) if args.quick else (0, 1, 2, 3, 4, 5, 6)
        per = 1 if args.quick else 5
        for start in ("close", "remote", "random"):
            for k in counts:
                sens.append(ChunkTask(method="icoil", level="sensitivity", start=start, n_obstacles=k,
                                      seeds=tuple(range(args.seed, args.seed + per)), boxes=args.boxes,
                                      extra_drive_args=drive))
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


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float] | None:
    """The Wilson score interval of a success rate (95 % by default); None for n = 0."""
    if n <= 0:
        return None
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5
    return max(0.0, centre - half), min(1.0, centre + half)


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
            # the episodes' median step times
            il = [s["il_p50_s"] for s in c["stats"] if s.get("il_p50_s")]
            co = [s["co_p50_s"] for s in c["stats"] if s.get("co_p50_s")]
            share = [s["mode_share"] for s in c["stats"]]
            lat = [x["command_latency_ms"] for x in recs if x.get("command_latency_ms")]
            n = len(recs)
            out.setdefault(method, {})[level] = {
                "episodes": n,
                "success_rate": len(ok) / n if n else None,
                "success_wilson95": wilson_interval(len(ok), n),
                "collisions": sum(x["outcome"] == "collision" for x in recs),
                "timeouts": sum(x["outcome"] == "timeout" for x in recs),
                "parking_time_s": {"mean": sum(ok) / len(ok), "max": max(ok), "min": min(ok)} if ok
                else {"mean": None, "max": None, "min": None},
                # 1 / the median over the episodes of each episode's median step (p50)
                "il_hz": 1.0 / statistics.median(il) if il else None,
                "co_hz": 1.0 / statistics.median(co) if co else None,
                "mode_share": {k: sum(s[k] for s in share) / len(share) for k in ("il", "co")} if share else None,
                # the twin's measured command latency: median of the episodes' p50s, and the max
                "latency_ms": {"p50": float(statistics.median(x["p50"] for x in lat)),
                               "max": max(x["max"] for x in lat)} if lat else None,
                # frames the controller answered with its deadline brake (docs/co.md "Answer deadline")
                "late_frames": {"frames": sum(s.get("late_frames", 0) for s in c["stats"]),
                                "of": sum(s.get("frames", 0) for s in c["stats"])} if c["stats"] else None,
                "failed_seeds": sorted(x["seed"] for x in recs if x["outcome"] != "success"),
                "errors": c["errors"],
            }
    return out


def table_md(res: dict, meta: dict) -> str:
    f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
    late = lambda c: "-" if not c else f"{c['frames']} / {c['of']}"  # noqa: E731
    ci = lambda c: "" if not c.get("success_wilson95") else (  # noqa: E731
        f" ({c['success_wilson95'][0]:.0%}-{c['success_wilson95'][1]:.0%})")
    lines = [f"# Evaluation ({meta['boxes']} boxes, seeds from {meta['seed']}, {meta['machine']})", ""]
    for level in LEVELS:
        rows = [(m, res[m][level]) for m in METHODS if m in res and level in res[m]]
        if not rows:
            continue
        lines += [f"## {level.capitalize()} task", "",
                  "| method | average (s) | max (s) | min (s) | success ratio (95 % Wilson) | collisions | timeouts | "
                  "episodes | IL share | IL Hz | CO Hz | latency p50 / max (ms) | late frames |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, c in rows:
            pt, ms, lat = c["parking_time_s"], c["mode_share"] or {}, c.get("latency_ms") or {}
            lines.append(f"| {m} | {f(pt['mean'], '.2f')} | {f(pt['max'], '.2f')} | {f(pt['min'], '.2f')} | "
                         f"{f(c['success_rate'], '.0%')}{ci(c)} | {c['collisions']} | {c['timeouts']} | {c['episodes']} | "
                         f"{f(ms.get('il'), '.0%')} | {f(c['il_hz'], '.0f')} | {f(c['co_hz'], '.0f')} | "
                         f"{f(lat.get('p50'), '.0f')} / {f(lat.get('max'), '.0f')} | {late(c.get('late_frames'))} |")
        lines.append("")
    lines.append("Parking time is sim seconds over successful episodes. Latency: the twin's measured wall time "
                 "from a frame on the wire to the command answering it (perception + controller; the command "
                 "acts that much later in sim time), median of the episodes' p50 and the largest. IL Hz, CO Hz: "
                 "1 / the controller's own step time (IL: the node's whole step; CO: the MPC), median of the "
                 "episodes' p50, on a machine shared by every worker's twin and perception. Late frames: "
                 "answered by the controller's brake at its answer deadline, of all frames. The paper "
                 "(CARLA, full-size car): iCOIL 94/91/92 %, IL 72/36/33 % on easy/normal/hard; IL 75 Hz, CO 18 Hz.")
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

