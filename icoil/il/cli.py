"""``icoil train`` and ``icoil collect``: thin wrappers over train() and collect().

Entry points (pyproject ``[project.entry-points."icoil.commands"]``):
``train = "icoil.il.cli:train_main"``, ``collect = "icoil.il.cli:collect_main"``.
"""

from __future__ import annotations

import argparse
import logging
import sys

from icoil.il.errors import ILError
from icoil.il.train import TrainConfig, train

__all__ = ["train_main", "build_train_parser", "collect_main", "build_collect_parser"]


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
    p.add_argument("dataset", nargs="+", help="dataset directories (card.json + shard_*.npz) from `icoil collect`; "
                   "several (the expert's and the DAgger rounds') are trained on as one")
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
    p.add_argument("--inputs", default=d.inputs, choices=("bev+state", "bev"),
                   help="bev+state: the BEV and the state vector (goal in the ego frame, speed, gear; beyond the "
                        "paper); bev: the paper's image-only network (default %(default)s)")
    p.add_argument("--lr-schedule", default=d.lr_schedule, choices=("cosine", "constant"))
    p.add_argument("--class-weighting", default=d.class_weighting, choices=("inverse_sqrt", "none"))
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: every core)")
    p.add_argument("--stop-zone", type=float, nargs=3, default=d.stop_zone, metavar=("X_M", "Y_M", "YAW_DEG"),
                   help="label stop where the goal is within X_M, Y_M and YAW_DEG of the ego pose "
                        "(default %(default)s; needs a dataset with state)")
    p.add_argument("--no-stop-zone", action="store_true", help="train on the expert's labels as they are")
    p.add_argument("--precision", default=d.precision, choices=("auto", "fp32", "bf16"),
                   help="auto: bfloat16 autocast where the CPU has native bf16, else fp32 (default %(default)s)")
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
                             conv_channels=args.conv_channels, fc_features=args.fc_features, inputs=args.inputs,
                             lr_schedule=args.lr_schedule, class_weighting=args.class_weighting,
                             num_threads=args.threads, precision=args.precision,
                             stop_zone=None if args.no_stop_zone else tuple(args.stop_zone))
        result = train(args.dataset if len(args.dataset) > 1 else args.dataset[0], args.out, config)
    except (ILError, ValueError) as exc:
        print(f"icoil train: error: {exc}", file=sys.stderr)
        return 2
    print(f"best epoch {result.best_epoch}: validation accuracy {result.best_val_accuracy:.3f} "
          f"({result.device}, {result.samples_per_s:.0f} samples/s); checkpoints {result.best_path}, {result.last_path}")
    return 0


def build_collect_parser() -> argparse.ArgumentParser:
    """The argument parser of ``icoil collect``."""
    from icoil.il.collect import STARTS, CollectConfig

    d = CollectConfig()
    p = argparse.ArgumentParser(prog="icoil collect", description="Drive the CO expert in the twin (in-process) "
                                "and record BEV images with the expert's action classes (docs/il.md).")
    p.add_argument("--out", required=True, help="new dataset directory")
    p.add_argument("--trim", metavar="SRC", help="instead of collecting: copy dataset SRC to --out without stop "
                   "runs longer than --max-stop-run")
    p.add_argument("--max-stop-run", type=int, default=d.max_stop_run, metavar="N",
                   help="keep at most N consecutive stop samples per episode (0: all; default %(default)s)")
    p.add_argument("--levels", nargs="+", default=list(d.levels), choices=list(d.levels))
    p.add_argument("--seeds", default=f"{d.seed_start}:{d.seed_stop}", metavar="A:B",
                   help="scenario seeds A..B-1 (default %(default)s; keep < 1000, evaluation uses 1000+)")
    p.add_argument("--starts", nargs="+", default=list(d.starts), choices=list(STARTS),
                   help="start kinds, rotated by seed (default: all)")
    p.add_argument("--dagger", type=float, default=d.dagger_p, metavar="P",
                   help="probability per segment that the learner (--learner) or the noisy expert drives "
                        "while the expert labels (default %(default)s)")
    p.add_argument("--learner", metavar="CKPT", help="IL checkpoint that drives perturbed segments")
    p.add_argument("--segment-frames", type=int, default=d.segment_frames, help="frames per driver segment")
    p.add_argument("--perturb-first-segment", action="store_true",
                   help="the first segment may be driven by the learner / noisy expert too (default: the expert)")
    p.add_argument("--noise-steer", type=float, default=d.noise_steer, help="noisy expert steer offset bound")
    p.add_argument("--stride-forward", type=int, default=d.stride_forward, help="record every n-th forward frame")
    p.add_argument("--stride-reverse", type=int, default=d.stride_reverse, help="record every n-th reverse frame")
    p.add_argument("--colour-jitter", type=float, default=d.colour_jitter, help="+- per RGB channel, 0..1 units")
    p.add_argument("--max-frames", type=int, default=d.max_frames, help="episode cap in 20 Hz frames")
    p.add_argument("--rng-seed", type=int, default=d.rng_seed, help="seed of the randomization and DAgger draws")
    p.add_argument("--workers", type=int, default=d.workers,
                   help="episodes run in this many processes (default %(default)s; the dataset is the same)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def collect_main(argv: list[str] | None = None) -> int:
    """Record IL demonstrations: the CO expert drives the twin (in-process), BEV + action classes."""
    import shlex

    from icoil.il.collect import CollectConfig, collect, parse_seeds, trim_dataset

    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_collect_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.trim:
            card = trim_dataset(args.trim, args.out, args.max_stop_run, command="icoil collect " + shlex.join(argv))
            print(f"{card['num_samples']} of {card['meta']['samples_before_trim']} samples kept "
                  f"({card['samples_forward']} forward, {card['samples_reverse']} reverse); "
                  f"per class {card['samples_per_class']}; card {args.out}/card.json")
            return 0
        a, b = parse_seeds(args.seeds)
        config = CollectConfig(levels=tuple(args.levels), seed_start=a, seed_stop=b, starts=tuple(args.starts),
                               dagger_p=args.dagger, learner=args.learner, segment_frames=args.segment_frames,
                               perturb_first_segment=args.perturb_first_segment,
                               noise_steer=args.noise_steer, stride_forward=args.stride_forward,
                               stride_reverse=args.stride_reverse, colour_jitter=args.colour_jitter,
                               max_frames=args.max_frames, max_stop_run=args.max_stop_run, rng_seed=args.rng_seed, workers=args.workers,
                               progress=not args.no_progress)
        card = collect(args.out, config, command="icoil collect " + shlex.join(argv))
    except (ILError, ValueError, OSError) as exc:
        print(f"icoil collect: error: {exc}", file=sys.stderr)
        return 2
    print(f"{card['num_samples']} samples ({card['samples_forward']} forward, {card['samples_reverse']} reverse) "
          f"from {card['episodes']} episodes; outcomes {card['meta'].get('episode_outcomes')}; "
          f"per class {card['samples_per_class']}; card {args.out}/card.json")
    return 0


if __name__ == "__main__":
    sys.exit(train_main())
