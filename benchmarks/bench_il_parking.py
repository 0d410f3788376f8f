"""IL-only parking in the twin, as a user runs it, plus the IL network's held-out confusion
matrix and its batch-1 inference time on one core.

    python benchmarks/bench_il_parking.py [--levels easy normal hard] [--episodes 50] [--seed 1000]
                                          [--model PATH] [--timeout 60] [--heldout DIR] [--skip-parking]
                                          [--skip-timing]

Parking: per level, a router, `icoil perceive` (BEV from the four cameras), `icoil drive --mode il`
and `icoil twin --lockstep --episodes N` (measured compute latency) as separate processes; seeds
1000.. (the shipped model was trained on seeds < 1000 only). Prints the success rate,
collisions, timeouts and parking times per level.

Held-out confusion matrix: on a dataset collected at evaluation seeds (`--heldout DIR`, e.g.
`icoil collect --out out/il_heldout --seeds 1000:1006`), rows the expert's class, columns IL's.

Inference: `ILPolicy.predict` (64 x 64 uint8 in, probabilities out) and the node's whole
`decide_image` on a 160 x 160 BEV (resize included), batch 1, torch on one thread, the process
pinned to one core; p50 and p99 in microseconds and Hz.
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


def icoil(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", *args], **kw)


def run_level(level: str, episodes: int, seed: int, model: str | None, timeout_s: float, out: Path) -> list[dict]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    procs = [icoil("router", "--listen", ep, stdout=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(icoil("perceive", "--ns", "/twin", "--connect", ep, "-q", stderr=subprocess.DEVNULL))
        drive = ["drive", "--mode", "il", "--connect", ep, "-q"] + (["--model", model] if model else [])
        procs.append(icoil(*drive, stderr=subprocess.DEVNULL))
        time.sleep(2.0)
        rec = out / f"{level}.json"
        twin = icoil("twin", "--level", level, "--seed", str(seed), "--episodes", str(episodes), "--lockstep",
                     "--command-wait", "5", "--timeout", str(timeout_s), "--connect", ep, "--out", str(rec), "-q",
                     stderr=subprocess.DEVNULL)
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


def parking(args, out: Path) -> None:
    print(f"IL-only parking, seeds {args.seed}..{args.seed + args.episodes - 1}, timeout {args.timeout:g} s sim, "
          f"records in {out}")
    print(f"{'level':<8} {'episodes':>8} {'success':>8} {'collisions':>10} {'timeouts':>8} "
          f"{'time mean':>9} {'max':>6} {'min':>6}  wall")
    for level in args.levels:
        t0 = time.perf_counter()
        recs = run_level(level, args.episodes, args.seed, args.model, args.timeout, out)
        wall = time.perf_counter() - t0
        ok = [r["parking_time_s"] for r in recs if r["outcome"] == "success"]
        col = sum(r["outcome"] == "collision" for r in recs)
        tout = sum(r["outcome"] == "timeout" for r in recs)
        stats = (f"{statistics.mean(ok):9.2f} {max(ok):6.2f} {min(ok):6.2f}" if ok else f"{'-':>9} {'-':>6} {'-':>6}")
        print(f"{level:<8} {len(recs):>8} {len(ok) / len(recs):>8.0%} {col:>10} {tout:>8} {stats}  {wall:.0f} s",
              flush=True)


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
    pred = np.concatenate([pol.logits(arrays.bev[i:i + 512]).argmax(axis=1) for i in range(0, len(arrays), 512)])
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
    import torch

    from icoil.il.node import ILControllerPolicy

    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    pol = ILControllerPolicy(args.model, num_threads=1)
    rng = np.random.default_rng(0)
    small = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    big = rng.integers(0, 256, (160, 160, 3), dtype=np.uint8)
    print(f"inference, batch 1, torch threads {torch.get_num_threads()}, variant {pol.il.variant}, "
          f"{args.inference_frames} frames:")
    for name, fn in (("ILPolicy.predict 64x64", lambda: pol.il.predict(small)),
                     ("node decide_image 160x160 (resize + predict)", lambda: pol.decide_image(big))):
        for _ in range(200):
            fn()
        t = np.empty(args.inference_frames)
        for i in range(t.size):
            t0 = time.perf_counter_ns()
            fn()
            t[i] = time.perf_counter_ns() - t0
        p50, p99 = np.percentile(t, 50) / 1e3, np.percentile(t, 99) / 1e3
        print(f"  {name:<46} p50 {p50:7.1f} us ({1e6 / p50:6.0f} Hz)   p99 {p99:7.1f} us ({1e6 / p99:6.0f} Hz)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["easy", "normal", "hard"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--model", help="IL checkpoint (default: the shipped model)")
    ap.add_argument("--timeout", type=float, default=60.0, help="episode timeout, sim seconds (twin default 60)")
    ap.add_argument("--heldout", default="out/il_heldout", help="held-out dataset for the confusion matrix")
    ap.add_argument("--inference-frames", type=int, default=5000)
    ap.add_argument("--skip-parking", action="store_true", help="only the confusion matrix and the timing")
    ap.add_argument("--skip-timing", action="store_true", help="no inference timing")
    ap.add_argument("--out", help="folder for the episode records (default: a temporary one)")
    args = ap.parse_args()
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
