"""``icoil calibrate``: tune HSA's lambda (and the window T) on validation seeds.

The paper tunes lambda "empirically"; here that is a sweep: every (lambda, T) candidate runs
iCOIL on the validation seeds of each level (seeds 500.., never the evaluation seeds >= 1000),
through the same chunk runner as ``icoil bench``. The best candidate (:func:`best_candidate`:
highest success rate, then fewest collisions, then, by default, the largest IL share, then the
shortest mean parking time) is written to the ``[hsa]`` table of the config (default: the
shipped ``icoil/config/icoil.toml``), with the sweep beside it. The command is
:func:`icoil.evaluation.cli.calibrate_main`.

Why the IL share before the parking time: HSA exists to hand IL, the fast mode, every frame it
can drive as safely as CO; among candidates that park as often and collide as rarely, the one
that uses IL most is the design point. ``prefer="time"`` ranks the parking time first instead.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from icoil.evaluation.bench import execute
from icoil.evaluation.runner import ChunkTask

VALIDATION_SEED0 = 500
PREFERENCES = ("il-share", "time")


def _check_prefer(prefer: str) -> None:
    if prefer not in PREFERENCES:
        raise ValueError(f"prefer must be one of {PREFERENCES}, got {prefer!r}")


def best_candidate(sweep: list[dict], prefer: str = "il-share") -> dict:
    """The sweep's best row: highest success rate, fewest collisions, then the larger IL share and
    the shorter mean parking time (``prefer="il-share"``) or the other way round (``"time"``)."""
    _check_prefer(prefer)

    def key(s: dict):
        share, time_s = s["il_share"] or 0.0, -(s["parking_time_mean_s"] or 1e9)
        return (s["success_rate"], -s["collisions"]) + ((share, time_s) if prefer == "il-share" else (time_s, share))

    return max(sweep, key=key)


def write_config(path: Path, values: dict, comment: str) -> None:
    lines = [f"# {line}" for line in comment.splitlines()] + ["[hsa]"]
    for k, v in values.items():
        lines.append(f"{k} = {json.dumps(v)}")
    path.write_text("\n".join(lines) + "\n")


def calibrate(lambdas, windows, levels, episodes: int, seed: int, boxes: str, workers: int,
              cluster: str | None, config: Path, out: Path, progress=lambda result: None,
              prefer: str = "il-share", command: str = "") -> tuple[list[dict], dict]:
    """Run the sweep; write ``out/sweep.json`` and the best candidate's ``[hsa]`` table to
    ``config`` (its comment: the command, when given, and every candidate's figures). Returns
    (the sweep's rows, the best row). ``progress`` gets each chunk result."""
    if seed + episodes > 1000:
        raise ValueError("validation seeds must stay below 1000 (evaluation seeds)")
    _check_prefer(prefer)  # before the sweep runs, not after
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="icoil_cal_"))
    tasks, cands = [], []
    for lam in lambdas:
        for win in windows:
            cfg = tmp / f"hsa_{lam}_{win}.toml"
            write_config(cfg, {"lambda_": lam, "window_frames": win}, "candidate")
            cands.append((lam, win, str(cfg)))
            for lv in levels:
                tasks.append(ChunkTask(method="icoil", level=lv, boxes=boxes,
                                       seeds=tuple(range(seed, seed + episodes)),
                                       extra_drive_args=("--hsa-config", str(cfg)),
                                       domain_id=1 + len(tasks) % 200))
    results = execute(tasks, workers, cluster, progress)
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
    best = best_candidate(sweep, prefer)
    (out / "sweep.json").write_text(json.dumps(sweep, indent=2))
    rows = "\n".join(f"  lambda {s['lambda_']:g}, T {s['window_frames']}: success {s['success_rate']:.0%} of "
                     f"{s['episodes']}, collisions {s['collisions']}, parking time "
                     + (f"{s['parking_time_mean_s']:.1f} s" if s["parking_time_mean_s"] else "-")
                     + f", IL share {(s['il_share'] or 0):.0%}" for s in sweep)
    write_config(config, {"lambda_": best["lambda_"], "window_frames": best["window_frames"],
                          "guard_frames": 20},
                 f"HSA thresholds for `icoil drive --mode icoil`, written by `icoil calibrate`\n"
                 f"from validation seeds {seed}..{seed + episodes - 1} of {', '.join(levels)} "
                 f"({boxes} boxes, preferring {prefer});\nevaluation seeds (>= 1000) are never used for tuning. "
                 f"Sweep: {out}/sweep.json\n" + (f"Made by: {command}\n" if command else "") + rows + "\n"
                 f"best: success {best['success_rate']:.0%}, collisions {best['collisions']}, "
                 f"IL share {best['il_share'] or 0:.0%}")
    return sweep, best
