"""Batch-1 CPU inference of the IL network on one core: p50 / p99 rate per variant and input size.

Run: ``.venv/bin/python benchmarks/bench_il.py [--frames 2000] [--sizes 64 96] [--model PATH]``

Each variant of icoil.il.infer.ILPolicy classifies the same random uint8 BEV images one at a
time (``predict``: input checks, uint8 -> float, the network, float64 softmax, argmax), with
``torch.set_num_threads(1)`` (``onnxruntime``: one intra-op thread, the cast inside the graph). Rates are 1 / latency: p50 from the median latency, p99 from the
99th-percentile latency (the slow tail). Outputs are checked against eager first.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from icoil.il.actions import DEFAULT_ACTION_TABLE
from icoil.il.infer import DEFAULT_VARIANT, VARIANTS, ILPolicy
from icoil.il.model import Checkpoint, ILNet, ILNetConfig, InputSpec, load_checkpoint


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{platform.node()} | {cpu} | {platform.system()} {platform.release()} | Python {platform.python_version()} | torch {torch.__version__}"


def random_checkpoint(size: int) -> Checkpoint:
    torch.manual_seed(0)
    cfg = ILNetConfig(input=InputSpec(height_px=size, width_px=size))
    return Checkpoint(net=ILNet(cfg).eval(), config=cfg, action_table=DEFAULT_ACTION_TABLE, metadata={})


def bench(policy: ILPolicy, bevs: np.ndarray, frames: int) -> tuple[float, float]:
    for i in range(100):
        policy.predict(bevs[i % len(bevs)])
    lat = np.empty(frames)
    for i in range(frames):
        t0 = time.perf_counter()
        policy.predict(bevs[i % len(bevs)])
        lat[i] = time.perf_counter() - t0
    return 1.0 / float(np.median(lat)), 1.0 / float(np.percentile(lat, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 96])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--model", help="a trained checkpoint (its input size replaces --sizes)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    print(f"threads: {torch.get_num_threads()}, frames per variant: {args.frames}, default variant: {DEFAULT_VARIANT}")
    checkpoints = [load_checkpoint(args.model)] if args.model else [random_checkpoint(s) for s in args.sizes]
    print(f"{'input':>7} {'variant':<38} {'p50 Hz':>8} {'p99 Hz':>8} {'max |dlogit|':>12}")
    for ck in checkpoints:
        spec = ck.config.input
        rng = np.random.default_rng(1)
        bevs = rng.integers(0, 256, (64, *spec.hwc), dtype=np.uint8)
        ref = ILPolicy(ck, variant="eager").logits(bevs)
        for variant in args.variants:
            policy = ILPolicy(ck, variant=variant)
            err = float(np.max(np.abs(policy.logits(bevs) - ref)))
            p50, p99 = bench(policy, bevs, args.frames)
            name = variant if policy.backend == variant else f"{variant} (ran {policy.backend})"
            print(f"{spec.height_px:>3}x{spec.width_px:<3} {name:<38} {p50:>8.0f} {p99:>8.0f} {err:>12.1e}")


if __name__ == "__main__":
    main()
