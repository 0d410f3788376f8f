"""IL-only parking in the twin, as a user runs it, plus the IL network's held-out confusion
matrix and its batch-1 inference time on one core.

    python benchmarks/bench_il_parking.py [--levels easy normal hard] [--episodes 50] [--seed 1000]
                                          [--round 5] [--model PATH] [--timeout 60] [--heldout DIR]
                                          [--compute-latency measured|zero]
                                          [--skip-parking] [--skip-timing] [--out DIR] [--summary DIR]
                                          [--pin-controller]

Parking: a router, `icoil perceive` (BEV from the four cameras), `icoil drive --mode il` and
`icoil twin --lockstep --episodes N` (measured compute latency) as separate processes, per level
and round; seeds 1000.. (the shipped model was trained on seeds < 1000 only). The seeds run in
rounds of `--round` seeds, each round on every level in turn, so a run stopped early has the
same seeds on every level after each complete round (the cumulative table is printed after each
round; `--summary DIR [DIR ...]` rebuilds it from the records of one or more runs). Prints the success rate, collisions,
timeouts and parking times (mean, max, min over the successes) per level, and the in-loop IL rate:
1 / the median of the controller's own IL step times (the status topic's measured `il_solve_time_s`,
the node's whole step), median over the episodes. `--pin-controller` gives the drive process the
last core to itself (taskset) and the router, perception and twin the others, as on the car.

Held-out confusion matrix: on a dataset collected at evaluation seeds (`--heldout DIR`, e.g.
`icoil collect --out out/il_heldout --seeds 1000:1006`), rows the expert's class, columns IL's.

Inference: `ILPolicy.predict` (64 x 64 uint8 in, probabilities out) and the node's whole step
`decide` on a frame as the controller node hands it (a 160 x 160 rgb8 BEV message decoded and
resized, the state made from the pose and the task, the network, the decision), batch 1, torch
on one thread, the process pinned to one core; p50 and p99 in microseconds and Hz.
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

import numpy as np


def core_sets(pin_controller: bool) -> tuple[list[str], list[str]]:
    """``taskset`` prefixes: (the controller's, everything else's). With ``pin_controller`` the
    drive process gets the last core to itself and the router, perception and twin the others
    (the car's set-up: the controller on its own core); otherwise no pinning."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if not pin_controller or len(cores) < 2:
        return [], []
    rest = ",".join(str(c) for c in cores[:-1])
    return ["taskset", "-c", str(cores[-1])], ["taskset", "-c", rest]


def run_level(level: str, episodes: int, seed: int, model: str | None, timeout_s: float, out: Path,
              compute_latency: str = "measured", pin_controller: bool = False) -> list[dict]:
    """Episodes ``seed .. seed + episodes - 1`` of ``level``; the records go to ``out/<level>_<seed>.json``,
    the controller's per-episode step statistics to ``out/stats-<level>-<seed>.json``."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    ctl_cpu, rest_cpu = core_sets(pin_controller)

    def icoil_on(cpu: list[str], *args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen([*cpu, sys.executable, "-m", "keyspace.cli_main", *args], **kw)

    procs = [icoil_on(rest_cpu, "router", "--listen", ep, stdout=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(icoil_on(rest_cpu, "perceive", "--ns", "/twin", "--connect", ep, "-q", stderr=subprocess.DEVNULL))
        drive = ["drive", "--mode", "il", "--connect", ep, "-q", "--stats-out", str(out / f"stats-{level}-{seed}.json")]
        procs.append(icoil_on(ctl_cpu, *drive, *(["--model", model] if model else []), stderr=subprocess.DEVNULL))
        time.sleep(2.0)
        rec = out / f"{level}_{seed}.json"
        twin = icoil_on(rest_cpu, "twin", "--level", level, "--seed", str(seed), "--episodes", str(episodes),
                        "--lockstep", "--command-wait", "5", "--timeout", str(timeout_s),
                        "--compute-latency", compute_latency, "--connect", ep, "--out", str(rec), "-q",
                        stderr=subprocess.DEVNULL)
        twin.wait()
        data = json.loads(rec.read_text())
        return data if isinstance(data, list) else [data]
    finally:
        for p in reversed(procs):
            p.terminate()  # the drive process writes its --stats-out on SIGTERM
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def il_hz(out: Path | None, level: str) -> str:
    """1 / the median over the level's episodes of the controller's median IL step (p50), from
    the drive processes' statistics (the status topic's ``il_solve_time_s``)."""
    p50 = []
    for f in sorted(out.glob(f"stats-{level}-*.json")) if out else []:
        p50 += [e["il_p50_s"] for e in json.loads(f.read_text()) if e.get("il_p50_s")]
    return f"{1.0 / statistics.median(p50):7.0f}" if p50 else f"{'-':>7}"


def table(records: dict[str, list[dict]], walls: dict[str, float], out: Path | None = None) -> None:
    print(f"{'level':<8} {'episodes':>8} {'seeds':>11} {'success':>8} {'collisions':>14} {'timeouts':>8} "
          f"{'time mean':>9} {'max':>6} {'min':>6} {'IL Hz':>7}  wall")
    for level, recs in records.items():
        if not recs:
            continue
        ok = [r["parking_time_s"] for r in recs if r["outcome"] == "success"]
        col = sum(r["outcome"] == "collision" for r in recs)
        ped = sum(r["outcome"] == "collision" and any(c.get("kind") == "pedestrian" for c in r.get("collisions", []))
                  for r in recs)
        tout = sum(r["outcome"] == "timeout" for r in recs)
        seeds = sorted(r["seed"] for r in recs)
        stats = (f"{statistics.mean(ok):9.2f} {max(ok):6.2f} {min(ok):6.2f}" if ok else f"{'-':>9} {'-':>6} {'-':>6}")
        print(f"{level:<8} {len(recs):>8} {f'{seeds[0]}..{seeds[-1]}':>11} {len(ok) / len(recs):>8.0%} "
              f"{f'{col} ({ped} ped)':>14} {tout:>8} {stats} {il_hz(out, level)}  {walls.get(level, 0.0):.0f} s",
              flush=True)


def load_records(out: Path, levels: list[str]) -> dict[str, list[dict]]:
    records: dict[str, list[dict]] = {level: [] for level in levels}
    for f in sorted(out.glob("*_*.json")):
        level = f.stem.rsplit("_", 1)[0]
        if level in records:
            data = json.loads(f.read_text())
            records[level] += data if isinstance(data, list) else [data]
    return records


def parking(args, out: Path) -> None:
    print(f"IL-only parking, seeds {args.seed}..{args.seed + args.episodes - 1} in rounds of {args.round}, "
          f"timeout {args.timeout:g} s sim, compute latency {args.compute_latency}, records in {out}", flush=True)
    records: dict[str, list[dict]] = {level: [] for level in args.levels}
    walls: dict[str, float] = {level: 0.0 for level in args.levels}
    stop = args.seed + args.episodes
    for first in range(args.seed, stop, args.round):
        n = min(args.round, stop - first)
        for level in args.levels:
            t0 = time.perf_counter()
            records[level] += run_level(level, n, first, args.model, args.timeout, out, args.compute_latency,
                                        args.pin_controller)
            walls[level] += time.perf_counter() - t0
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"after seeds {args.seed}..{first + n - 1} (load {load:.1f}):", flush=True)
        table(records, walls, out)


def confusion(args) -> None:
    from icoil.il.dataset import load_dataset
    from icoil.il.infer import ILPolicy
    from icoil.il.model import load_checkpoint
    from icoil.il.plots import confusion_matrix

    if not args.heldout or not Path(args.heldout, "card.json").is_file():
        print(f"held-out confusion: no dataset at {args.heldout!r} (collect one at seeds >= 1000); skipped")
        return
    arrays = load_dataset(args.heldout)
    pol = ILPolicy(load_checkpoint(args.model))
    if pol.state_dim and tuple(arrays.state_features) != tuple(pol.state_features):
        print(f"held-out confusion: {args.heldout} has state {arrays.state_features}, the model takes "
              f"{pol.state_features}; skipped")
        return
    st = (lambda i: arrays.state[i:i + 512]) if pol.state_dim else (lambda i: None)  # noqa: E731
    logits = np.concatenate([pol.logits(arrays.bev[i:i + 512], st(i)) for i in range(0, len(arrays), 512)])
    pred = logits.argmax(axis=1)
    eager = ILPolicy(pol_ck := load_checkpoint(args.model), variant="eager")
    ref = np.concatenate([eager.logits(arrays.bev[i:i + 512], st(i)) for i in range(0, len(arrays), 512)])
    print(f"held-out, {pol.backend} against eager: max |logit difference| {np.max(np.abs(logits - ref)):.1e}, "
          f"same argmax on {np.mean(pred == ref.argmax(axis=1)):.2%} of {len(arrays)} images ({pol_ck.path})")
    truth = arrays.action.astype(np.int64)
    m = confusion_matrix(truth, pred, pol.action_table.num_classes)
    labels = [pol.action_table.label(i) for i in range(pol.action_table.num_classes)]
    print(f"held-out confusion ({args.heldout}: {len(arrays)} samples, seeds {arrays.card['seeds'][0]}.."
          f"{arrays.card['seeds'][-1]}), rows expert, columns IL; accuracy {np.mean(truth == pred):.3f}")
    for name, sel in (("forward", arrays.direction == 1), ("reverse", arrays.direction == -1)):
        if sel.any():
            print(f"  {name} frames: accuracy {np.mean(truth[sel] == pred[sel]):.3f} ({int(sel.sum())})")
    print("        " + " ".join(f"{lb:>6}" for lb in labels))
    for lb, row in zip(labels, m):
        print(f"{lb:>7} " + " ".join(f"{v:>6d}" for v in row))


def inference(args) -> None:
    """p50 / p99 / p99.9 of ``predict`` and the node's whole step ``decide`` per variant, in one process.

    The variants are timed in interleaved blocks (``--inference-blocks``), so a change of load
    on this shared machine hits them alike; the process is pinned to one core, torch on one thread.
    """
    import torch

    from keyspace import msgs

    from icoil.co.geometry import LotBounds, Pose2D
    from icoil.co.controller import ParkingTask
    from icoil.controller_node import Frame
    from icoil.il.node import ILControllerPolicy

    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    pols = {v: ILControllerPolicy(args.model, variant=v, num_threads=1) for v in args.variants}
    rng = np.random.default_rng(0)
    small = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    big = rng.integers(0, 256, (160, 160, 3), dtype=np.uint8)
    state = np.array([0.8, -0.9, 0.0, 1.0, 0.2, 1.0], np.float32)
    first = pols[args.variants[0]].il
    st = state if first.state_dim else None
    ref = first.logits(small[None], st)
    # the node's step on what the controller node hands it: a BEV message (160 x 160 rgb8, as
    # `icoil perceive` publishes it), the odometry's pose and the parking task
    frame = Frame(stamp_ns=1, ego=(-1.2, 0.9, 0.0, 0.2, None), boxes=[],
                  task=ParkingTask(goal=Pose2D(x=0.25, y=-0.67, yaw=1.5708), lot=LotBounds()),
                  bev=msgs.image(big, 1, "twin/base_link", "rgb8"))
    load0 = os.getloadavg()[0]
    print(f"inference, batch 1, torch threads {torch.get_num_threads()}, one core, gc frozen, "
          f"{args.inference_frames} frames per case in {args.inference_blocks} interleaved blocks, "
          f"load {load0:.2f} at start:")
    cases = [(f"{v}: predict 64x64", lambda p=p: p.il.predict(small, st)) for v, p in pols.items()]
    cases += [(f"{v}: decide (the node's whole step) 160x160", lambda p=p: p.decide(frame)) for v, p in pols.items()]
    for name, fn in cases:
        for _ in range(300):
            fn()
    per_block = max(1, args.inference_frames // args.inference_blocks)
    times: dict[str, list[np.ndarray]] = {name: [] for name, _ in cases}
    for _ in range(args.inference_blocks):
        for name, fn in cases:
            t = np.empty(per_block)
            for i in range(per_block):
                t0 = time.perf_counter_ns()
                fn()
                t[i] = time.perf_counter_ns() - t0
            times[name].append(t)
    for name, _ in cases:
        t = np.concatenate(times[name]) / 1e3
        p50, p99, p999 = np.percentile(t, [50, 99, 99.9])
        print(f"  {name:<50} p50 {p50:7.1f} us ({1e6 / p50:5.0f} Hz)  p99 {p99:7.1f} us ({1e6 / p99:5.0f} Hz)"
              f"  p99.9 {p999:7.1f} us")
    for v, p in pols.items():
        diff = float(np.max(np.abs(p.il.logits(small[None], st) - ref)))
        print(f"  {v}: runs as {p.il.backend}, max |logit - {args.variants[0]}| = {diff:.1e}")
    print(f"  load {load0:.2f} -> {os.getloadavg()[0]:.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--model", help="IL checkpoint (default: the shipped model)")
    ap.add_argument("--timeout", type=float, default=60.0, help="episode timeout, sim seconds (twin default 60)")
    ap.add_argument("--heldout", default="out/il_heldout", help="held-out dataset for the confusion matrix")
    ap.add_argument("--inference-frames", type=int, default=5000)
    ap.add_argument("--inference-blocks", type=int, default=10)
    ap.add_argument("--variants", nargs="+", default=["torchscript_optimized", "onnxruntime"],
                    help="inference variants to time (the first is the reference for the logit check)")
    ap.add_argument("--compute-latency", choices=["measured", "zero"], default="measured",
                    help="twin lockstep: commands act after the measured wall time (load-dependent) or at once")
    ap.add_argument("--round", type=int, default=5, help="seeds per round (every level runs each round)")
    ap.add_argument("--summary", metavar="DIR", nargs="+", help="only print the table of the records in DIR(s)")
    ap.add_argument("--skip-parking", action="store_true", help="only the confusion matrix and the timing")
    ap.add_argument("--skip-timing", action="store_true", help="no inference timing")
    ap.add_argument("--out", help="folder for the episode records (default: a temporary one)")
    ap.add_argument("--pin-controller", action="store_true",
                    help="the drive process on the last core alone, the router, perception and twin on the others")
    args = ap.parse_args()
    if args.summary:
        records: dict[str, list[dict]] = {level: [] for level in args.levels}
        for d in args.summary:
            for level, recs in load_records(Path(d), args.levels).items():
                records[level] += recs
        table(records, {}, Path(args.summary[0]) if len(args.summary) == 1 else None)
        return 0
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"cpus {os.cpu_count()} | python {platform.python_version()}")
    from icoil.il.model import load_checkpoint

    meta = load_checkpoint(args.model).metadata
    print(f"model: {args.model or 'shipped default'}: epoch {meta.get('epoch')}, validation accuracy "
          f"{meta.get('val_accuracy', float('nan')):.3f}")
    confusion(args)
    if not args.skip_timing:
        inference(args)
    if not args.skip_parking:
        out = Path(args.out or tempfile.mkdtemp(prefix="il_parking_"))
        out.mkdir(parents=True, exist_ok=True)
        parking(args, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
