"""``icoil calibrate``: tune HSA's lambda (and the window T) on validation seeds.

The paper tunes lambda "empirically"; here that is a sweep: every (lambda, T) candidate runs
iCOIL on the validation seeds of each level (seeds 500.., never the evaluation seeds >= 1000),
through the same chunk runner as ``icoil bench``. The best candidate (highest success rate,
then fewest collisions, then shortest mean parking time) is written to the ``[hsa]`` table of
the config (default: the shipped ``icoil/config/icoil.toml``), with the sweep beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from icoil.evaluation.bench import execute
from icoil.evaluation.runner import ChunkTask
from icoil.icoil_policy import DEFAULT_HSA_CONFIG

VALIDATION_SEED0 = 500


def write_config(path: Path, values: dict, comment: str) -> None:
    lines = [f"# {line}" for line in comment.splitlines()] + ["[hsa]"]
    for k, v in values.items():
        lines.append(f"{k} = {json.dumps(v)}")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Sweep HSA's lambda and T on validation seeds; write the best to the config."""
    from keyspace.cli import add_log_args, setup_logging

    p = argparse.ArgumentParser(prog="icoil calibrate", description=main.__doc__)
    p.add_argument("--lambdas", type=float, nargs="+", default=[0.01, 0.05, 0.2, 1.0])
    p.add_argument("--windows", type=int, nargs="+", default=[20], help="T values (frames)")
    p.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    p.add_argument("--episodes", type=int, default=6, help="validation seeds per level and candidate")
    p.add_argument("--seed", type=int, default=VALIDATION_SEED0)
    p.add_argument("--boxes", default="perception", choices=("perception", "ground-truth"))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--cluster", metavar="ADDRESS")
    p.add_argument("--config", default=str(DEFAULT_HSA_CONFIG), help="where to write the [hsa] values")
    p.add_argument("--out", default="out/calibrate", help="folder for the sweep results")
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    if args.seed + args.episodes > 1000:
        print("icoil calibrate: validation seeds must stay below 1000 (evaluation seeds)", file=sys.stderr)
        return 2
    from tqdm import tqdm

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="icoil_cal_"))
    tasks, cands = [], []
    for lam in args.lambdas:
        for win in args.windows:
            cfg = tmp / f"hsa_{lam}_{win}.toml"
            write_config(cfg, {"lambda_": lam, "window_frames": win}, "candidate")
            cands.append((lam, win, str(cfg)))
            for lv in args.levels:
                tasks.append(ChunkTask(method="icoil", level=lv, boxes=args.boxes,
                                       seeds=tuple(range(args.seed, args.seed + args.episodes)),
                                       extra_drive_args=("--hsa-config", str(cfg)),
                                       domain_id=1 + len(tasks) % 200))
    bar = tqdm(total=sum(len(t.seeds) for t in tasks), unit="episode", file=sys.stderr, mininterval=1.0)
    results = execute(tasks, args.workers, args.cluster, lambda r: bar.update(len(r.task["seeds"])))
    bar.close()
    sweep = []
    for lam, win, cfg in cands:
        recs, stats = [], []
        for r in results:
            if cfg in r.task["extra_drive_args"]:
                recs += r.records
                stats += r.stats
        ok = [x["parking_time_s"] for x in recs if x["outcome"] == "success"]
        share = [s["mode_share"]["il"] for s in stats]
        sweep.append({"lambda_": lam, "window_frames": win, "episodes": len(recs),
                      "success_rate": len(ok) / len(recs) if recs else 0.0,
                      "collisions": sum(x["outcome"] == "collision" for x in recs),
                      "parking_time_mean_s": sum(ok) / len(ok) if ok else None,
                      "il_share": sum(share) / len(share) if share else None})
    best = max(sweep, key=lambda s: (s["success_rate"], -s["collisions"], -(s["parking_time_mean_s"] or 1e9),
                                     s["il_share"] or 0.0))
    (out / "sweep.json").write_text(json.dumps(sweep, indent=2))
    write_config(Path(args.config), {"lambda_": best["lambda_"], "window_frames": best["window_frames"],
                                     "guard_frames": 20},
                 f"HSA thresholds for `icoil drive --mode icoil`, written by `icoil calibrate`\n"
                 f"from validation seeds {args.seed}..{args.seed + args.episodes - 1} of {', '.join(args.levels)} "
                 f"({args.boxes} boxes);\nevaluation seeds (>= 1000) are never used for tuning. Sweep: {out}/sweep.json\n"
                 f"best: success {best['success_rate']:.0%}, collisions {best['collisions']}, "
                 f"IL share {best['il_share'] or 0:.0%}")
    print(f"{'lambda':>8} {'T':>4} {'success':>8} {'collisions':>10} {'time':>7} {'IL share':>8}")
    for s in sweep:
        t = f"{s['parking_time_mean_s']:.2f}" if s["parking_time_mean_s"] else "-"
        print(f"{s['lambda_']:>8} {s['window_frames']:>4} {s['success_rate']:>8.0%} {s['collisions']:>10} {t:>7} "
              f"{(s['il_share'] or 0):>8.0%}")
    print(f"best: lambda {best['lambda_']}, T {best['window_frames']} -> written to {args.config}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
