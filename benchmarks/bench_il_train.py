"""IL training throughput: samples per second through forward + backward + Adam, per layout and precision.

    python benchmarks/bench_il_train.py [--threads 1 2] [--seconds 5] [--rounds 3] [--batch-size 64]

The shipped network (64 x 64 BEV + the state vector, 11 classes) on random data, in the four
combinations of memory layout (NCHW, channels-last) and precision (float32, bfloat16 autocast),
one after the other in interleaved rounds so a load change on this shared machine hits them
alike. `icoil train` runs channels-last with bf16 autocast where the CPU has native bf16
(`TrainConfig.precision="auto"`). Prints the machine, the load, and the median samples/s of each
case with its ratio to NCHW float32 (the loop `icoil train` ran before).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch
from torch import nn

from icoil.il.model import ILNet, ILNetConfig
from icoil.il.state import STATE_FEATURES

CASES = (("nchw", False), ("nchw", True), ("channels_last", False), ("channels_last", True))


def rate(layout: str, bf16: bool, batch: int, seconds: float) -> float:
    torch.manual_seed(0)
    fmt = torch.channels_last if layout == "channels_last" else torch.contiguous_format
    net = ILNet(ILNetConfig(state_features=STATE_FEATURES)).to(memory_format=fmt).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = (torch.rand(batch, 3, 64, 64) * 255).contiguous(memory_format=fmt)
    s = torch.randn(batch, len(STATE_FEATURES))
    y = torch.randint(0, 11, (batch,))

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits = net(x, s)
        loss = nn.functional.cross_entropy(logits.float(), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step()
        n += batch
    return n / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    ap.add_argument("--seconds", type=float, default=5.0, help="per case and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=64)
    args = ap.parse_args()
    try:
        native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        native = False
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | cpus {os.cpu_count()} | "
          f"torch {torch.__version__} | native bf16 {native} | load {os.getloadavg()[0]:.2f}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        got: dict[tuple[str, bool], list[float]] = {c: [] for c in CASES}
        for _ in range(args.rounds):
            for layout, bf16 in CASES:
                got[(layout, bf16)].append(rate(layout, bf16, args.batch_size, args.seconds))
        base = statistics.median(got[("nchw", False)])
        print(f"{threads} thread(s), batch {args.batch_size}, median of {args.rounds} rounds "
              f"(load now {os.getloadavg()[0]:.2f}):")
        for layout, bf16 in CASES:
            r = statistics.median(got[(layout, bf16)])
            print(f"  {layout:<14} {'bf16 autocast' if bf16 else 'float32':<14} {r:7.0f} samples/s  "
                  f"x{r / base:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
