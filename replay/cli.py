"""``icoil record``, ``icoil play``, ``icoil inspect`` and ``icoil resim``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from keyspace.cli import StopFlag, add_log_args, add_zenoh_args, session_config, setup_logging

from .errors import ReplayError


def _add_topics(p: argparse.ArgumentParser) -> None:
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="only these topics: exact names, prefixes (/twin) or globs "
                        "('/twin/camera/*/image_raw'); default all")


def record_main(argv: list[str] | None = None) -> int:
    """Record the key space into a ROS 2 MCAP file (SIGINT/SIGTERM finalizes it)."""
    from keyspace.node import Node

    from .record import Recorder, RecorderConfig
    from .writer import WriterConfig

    p = argparse.ArgumentParser(prog="icoil record", description=record_main.__doc__)
    p.add_argument("out", metavar="OUT.mcap", help="file to write (with --bag-dir: a rosbag2 folder)")
    _add_topics(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--bag-dir", action="store_true",
                   help="write a rosbag2 folder OUT/ (OUT_0.mcap + metadata.yaml) instead of one file")
    p.add_argument("--chunk-size", type=int, default=1024 * 1024, metavar="BYTES",
                   help="close a chunk after this many uncompressed bytes (default 1 MiB)")
    p.add_argument("--chunk-period", type=float, default=1.0, metavar="S",
                   help="close a chunk at least every S seconds (default 1): a killed recorder "
                        "loses at most that")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    add_zenoh_args(p)
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    out = Path(args.out)
    if args.bag_dir:
        folder = out.with_suffix("") if out.suffix == ".mcap" else out
        out = folder / f"{folder.name}_0.mcap"
    cfg = RecorderConfig(topics=tuple(args.topics or ()), writer=WriterConfig(
        chunk_size_bytes=args.chunk_size, chunk_period_s=args.chunk_period,
        compression=args.compression, bag_dir=args.bag_dir))
    stop = StopFlag()
    try:
        with Node("icoil_record", config=session_config(args)) as node:
            with Recorder(node.session, out, domain_id=node.domain_id, config=cfg) as rec:
                print(f"recording domain {node.domain_id} to {out}", file=sys.stderr, flush=True)
                deadline = None if args.duration is None else time.monotonic() + args.duration
                while not stop.is_set():
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        break
                    stop.wait(0.5 if left is None else min(0.5, left))
            stats = rec.stats()
    except (ReplayError, OSError) as exc:
        print(f"icoil record: {exc}", file=sys.stderr)
        return 1
    w = max((len(s.topic) for s in stats), default=5)
    print(f"{out}: {sum(s.count for s in stats)} messages on {len(stats)} topics")
    print(f"  {'topic':<{w}} {'count':>7} {'MB':>8} {'drops':>6} {'overflow':>8}  type")
    for s in stats:
        print(f"  {s.topic:<{w}} {s.count:>7} {s.bytes / 1e6:>8.3f} {s.drops:>6} {s.overflow:>8}  {s.typename}")
    extra = [f"{k}: {v}" for k, v in (("ignored keys", rec.ignored_keys),
                                      ("missing attachments", rec.missing_attachment),
                                      ("write errors", rec.write_errors)) if v]
    extra += [f"unknown type {t}: {n}" for t, n in rec.unknown_types.items()]
    if extra:
        print("  " + "; ".join(extra))
    print(f"drops: {sum(s.drops + s.overflow for s in stats)}")
    return 0


def play_main(argv: list[str] | None = None) -> int:
    """Republish a recording on its original keys with its original timing."""
    from tqdm import tqdm

    from keyspace.node import Node

    from .play import PlayConfig, Player
    from .reader import open_recording

    p = argparse.ArgumentParser(prog="icoil play", description=play_main.__doc__)
    p.add_argument("recording", metavar="IN.mcap")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, metavar="R", help="time scale (2 = twice as fast)")
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    _add_topics(p)
    p.add_argument("--loop", action="store_true", help="start over at the end until interrupted")
    p.add_argument("--start", type=float, metavar="S", help="skip the first S seconds")
    p.add_argument("--end", type=float, metavar="E", help="stop E seconds after the recording's start")
    p.add_argument("--wait", type=float, default=0.3, metavar="S",
                   help="seconds to let subscribers discover the publishers first (default 0.3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_zenoh_args(p)
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    if args.rate is not None and args.rate <= 0:
        p.error("--rate must be > 0")
    stop = StopFlag()
    try:
        rec = open_recording(args.recording)
        cfg = PlayConfig(rate=None if args.fast else args.rate, topics=tuple(args.topics or ()),
                         loop=args.loop, start_s=args.start, end_s=args.end)
        with Node("icoil_play", config=session_config(args)) as node:
            player = Player(node, rec, cfg)
            stop.wait(args.wait)
            with tqdm(total=player.total(), unit="msg", file=sys.stderr,
                      disable=args.no_progress) as bar:
                res = player.run(stop.is_set, bar.update)
    except (ReplayError, OSError) as exc:
        print(f"icoil play: {exc}", file=sys.stderr)
        return 1
    print(f"published {res.published} messages in {res.wall_s:.3f} s"
          f"{f' ({res.loops} loops)' if res.loops > 1 else ''}", file=sys.stderr)
    return 0


def inspect_main(argv: list[str] | None = None) -> int:
    """Topics, counts, rates, gaps and time range of a recording; plot or repair it."""
    from .inspect import recover, report, summarize
    from .reader import open_recording

    p = argparse.ArgumentParser(prog="icoil inspect", description=inspect_main.__doc__)
    p.add_argument("recording", metavar="IN.mcap")
    p.add_argument("--plot", metavar="OUT.png", help="trajectory, commands and controller modes")
    p.add_argument("--ns", metavar="NS", help="vehicle namespace to plot (default: the first found)")
    p.add_argument("--recover", metavar="OUT.mcap",
                   help="rewrite the readable part into a finalized file")
    p.add_argument("--gap", type=float, default=0.5, metavar="S",
                   help="report per-topic time gaps longer than S seconds (default 0.5)")
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    try:
        rec = open_recording(args.recording)
        print(report(summarize(rec, gap_threshold_s=args.gap)))
        if args.recover:
            n = recover(rec, args.recover)
            print(f"recovered {n} messages into {args.recover}")
        if args.plot:
            from .plot import plot_run

            drawn = plot_run(rec, args.plot, args.ns)
            print(f"plot: {args.plot} ({', '.join(f'{k} {v}' for k, v in drawn.items())})")
    except (ReplayError, OSError) as exc:
        print(f"icoil inspect: {exc}", file=sys.stderr)
        return 1
    return 0


def _make_policy(mode: str, sets: list[str], model: str | None, hsa_config: str | None = None,
                 shield: bool = True):
    """A fresh controller policy of ``mode``; ``sets`` override COConfig (CO only); for icoil,
    ``hsa_config`` and ``shield`` as ``icoil drive --hsa-config / --no-shield``."""
    from .overrides import apply_overrides

    if mode == "co":
        from icoil.co.controller import COConfig
        from icoil.co.node import COPolicy

        return COPolicy(apply_overrides(COConfig(), sets))
    if sets:
        raise ReplayError(f"--set applies to --mode co (COConfig); mode {mode} has no overrides")
    from icoil.cli import make_policy

    return make_policy(mode, model, hsa_config, shield=shield)


def resim_main(argv: list[str] | None = None) -> int:
    """Re-run the controller on a recording's inputs and diff its commands with the recorded
    ones (exit 1 at a divergence); or, with --can, replay recorded CAN frames into a bridge."""
    import json

    from tqdm import tqdm

    from .reader import open_recording

    p = argparse.ArgumentParser(prog="icoil resim", description=resim_main.__doc__)
    p.add_argument("recording", metavar="IN.mcap")
    p.add_argument("--mode", default="co", help="controller mode: co, il, icoil (default co)")
    p.add_argument("--model", metavar="PATH", help="IL checkpoint for --mode il / icoil")
    p.add_argument("--hsa-config", metavar="FILE.toml",
                   help="--mode icoil: the HSA thresholds the recorded run used (as icoil drive)")
    p.add_argument("--no-shield", action="store_true",
                   help="--mode icoil: the recorded run had no IL safety check (icoil drive --no-shield)")
    p.add_argument("--ns", default=None, help="vehicle namespace (default /twin; /car with --can)")
    p.add_argument("--boxes", default="ground-truth", choices=("ground-truth", "perception"),
                   help="which boxes the recorded controller used (as icoil drive --boxes)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a COConfig setting, dotted into its groups: mpc.d_safe_m=0.06, "
                        "tracking.fwd_speed_mps=0.2 (repeatable; values are Python literals)")
    p.add_argument("--tol", type=float, default=1e-6, help="absolute tolerance per field (default 1e-6)")
    p.add_argument("--ignore", nargs="+", default=[], metavar="FIELD",
                   help="fields not compared (e.g. header.stamp)")
    p.add_argument("--inputs-wait", type=float, default=2.0, metavar="S",
                   help="the recorded controller's --inputs-wait (default 2)")
    p.add_argument("--first", action="store_true", help="stop at the first divergence")
    p.add_argument("--can", action="store_true",
                   help="CAN replay: feed <ns>/can/rx into a fresh bridge core and diff its "
                        "odometry and vehicle status with the recorded ones")
    p.add_argument("--pose-tol", type=float, metavar="M",
                   help="--can: tolerance on the integrated pose (default --tol; about 1e-3 for "
                        "frames stamped at receive time, see docs/replay.md)")
    p.add_argument("--out", metavar="DIFF.json", help="write the result as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    try:
        rec = open_recording(args.recording)
        if args.can:
            from .canreplay import CanReplayConfig, replay_can

            cfg = CanReplayConfig(namespace=args.ns or "/car", tol=args.tol, pose_tol_m=args.pose_tol,
                                  ignore=tuple(args.ignore))
            result = replay_can(rec, cfg)
        else:
            from .resim import ResimConfig, count_frames, resim

            cfg = ResimConfig(namespace=args.ns or "/twin", boxes=args.boxes, tol=args.tol,
                              ignore=tuple(args.ignore), inputs_wait_s=args.inputs_wait,
                              stop_at_first=args.first)
            policy = _make_policy(args.mode, args.sets, args.model, args.hsa_config, shield=not args.no_shield)
            with tqdm(total=count_frames(rec, cfg), unit="frame", file=sys.stderr,
                      disable=args.no_progress) as bar:
                result = resim(rec, policy, cfg, bar.update)
    except (ReplayError, OSError, ValueError) as exc:
        print(f"icoil resim: {exc}", file=sys.stderr)
        return 2
    out = result.to_dict()
    if not args.can:
        out.update({"mode": args.mode, "boxes": args.boxes, "overrides": args.sets, "tol": args.tol})
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=2))
    print(result.summary())
    return 1 if result.diverged else 0
