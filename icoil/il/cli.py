"""``icoil train``: train the IL network on a demonstration dataset (a thin wrapper over train()).

Entry point (pyproject ``[project.entry-points."icoil.commands"]``):
``train = "icoil.il.cli:train_main"``.
"""

from __future__ import annotations

import argparse
import logging
import sys

from icoil.il.errors import ILError
from icoil.il.train import TrainConfig, train

__all__ = ["train_main", "build_train_parser"]


def _triple(text: str) -> tuple[int, int, int]:
    parts = [int(p) for p in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated integers, got {text!r}")
    return tuple(parts)  # type: ignore[return-value]


def build_train_parser() -> argparse.ArgumentParser:
    """The argument parser of ``icoil train``."""
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="icoil train", description="Train the IL network (cross-entropy, "
                                "validation on held-out episodes, best/last checkpoints, curves, confusion).")
    p.add_argument("dataset", help="dataset directory (card.json + shard_*.npz), e.g. from `icoil collect`")
    p.add_argument("--out", default="out/il", help="output directory (default: %(default)s)")
    p.add_argument("--epochs", type=int, default=d.epochs, help="default: %(default)s (the paper: 300)")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.learning_rate, help="Adam learning rate")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--val-fraction", type=float, default=d.val_fraction, help="share of episodes held out")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default=d.device, choices=("auto", "cpu", "cuda"))
    p.add_argument("--conv-channels", type=_triple, default=d.conv_channels, metavar="C1,C2,C3")
    p.add_argument("--fc-features", type=_triple, default=d.fc_features, metavar="F1,F2,F3")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def train_main(argv: list[str] | None = None) -> int:
    """Run ``icoil train``; returns the process exit status."""
    args = build_train_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.lr,
                             weight_decay=args.weight_decay, val_fraction=args.val_fraction, seed=args.seed,
                             device=args.device, progress=not args.no_progress,
                             conv_channels=args.conv_channels, fc_features=args.fc_features)
        result = train(args.dataset, args.out, config)
    except (ILError, ValueError) as exc:
        print(f"icoil train: error: {exc}", file=sys.stderr)
        return 2
    print(f"best epoch {result.best_epoch}: validation accuracy {result.best_val_accuracy:.3f} "
          f"({result.device}); checkpoints {result.best_path}, {result.last_path}")
    return 0


if __name__ == "__main__":
    sys.exit(train_main())
