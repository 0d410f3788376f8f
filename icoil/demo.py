"""``icoil demo``: the main job. One lockstep parking episode in the twin, as a user would run
it: the embedded router (started here when none answers), the twin and the controller as
separate processes, every topic recorded to ``demo.mcap``, then the pictures and a summary."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args, add_zenoh_args

    p = argparse.ArgumentParser(prog="icoil demo", description=main.__doc__)
    p.add_argument("--out", default="out", help="output folder (default out/)")
    p.add_argument("--level", default="normal", choices=("easy", "normal", "hard"))
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--mode", default="co", help="controller mode (default co)")
    p.add_argument("--boxes", default="ground-truth", choices=("ground-truth", "perception"))
    p.add_argument("--no-record", action="store_true", help="do not write demo.mcap")
    p.add_argument("--no-cameras", action="store_true", help="the twin renders no cameras (faster)")
    add_zenoh_args(p)
    add_log_args(p)
    return p


def _spawn(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", *args], **kw)


def main(argv: list[str] | None = None) -> int:
    """Park the car once in the twin (router, twin, controller), record it, plot it."""
    args = build_parser().parse_args(argv)
    from keyspace.cli import session_config, setup_logging, zenoh_argv
    from keyspace.node import Node
    from keyspace.session import ensure_router

    setup_logging(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = session_config(args)
    zargs = zenoh_argv(args)
    episode_json = out / "episode.json"
    mcap = out / "demo.mcap"
    for stale in (episode_json, mcap):
        stale.unlink(missing_ok=True)
    ns = "/twin"
    print(f"icoil demo: {args.level} level, seed {args.seed}, mode {args.mode}, boxes from {args.boxes}")
    with ensure_router(cfg) as router:
        if router is not None:
            print(f"started the embedded Zenoh router on {cfg.router_endpoint()}")
        with Node("demo_recorder", "/", config=cfg) as rec_node:
            recorder = None
            if not args.no_record:
                from replay.record import Recorder
                recorder = Recorder(rec_node.session, mcap, domain_id=cfg.domain_id)
            procs = []
            twin_rc = None
            try:
                if args.boxes == "perception":
                    procs.append(_spawn(["perceive", "--ns", ns, *zargs]))
                procs.append(_spawn(["drive", "--mode", args.mode, "--ns", ns, "--boxes", args.boxes, *zargs]))
                time.sleep(1.0)  # let the controller declare its subscriptions
                twin_args = ["twin", "--level", args.level, "--seed", str(args.seed), "--lockstep", "--ns", ns,
                             "--out", str(episode_json), "--progress", *zargs]
                if args.no_cameras:
                    twin_args.append("--no-cameras")
                twin = _spawn(twin_args)
                twin_rc = twin.wait()
            except KeyboardInterrupt:
                print("interrupted", file=sys.stderr)
                return 130
            finally:
                for p in procs:
                    if p.poll() is None:
                        p.send_signal(signal.SIGTERM)
                for p in procs:
                    try:
                        p.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        p.kill()
                if recorder is not None:
                    time.sleep(0.3)
                    recorder.close()
    if not episode_json.exists():
        print(f"icoil demo: the twin exited ({twin_rc}) without an episode record", file=sys.stderr)
        return 2
    record = json.loads(episode_json.read_text())
    summary = {"outcome": record["outcome"], "parking_time_s": record["parking_time_s"],
               "level": args.level, "seed": args.seed, "mode": args.mode, "boxes": args.boxes,
               "final_pose_error": record["final_pose_error"]}
    if recorder is not None:
        from icoil.evaluation.plots import collect, plot_modes, plot_trajectory, summarize

        series = collect(mcap, ns)
        summary.update(summarize(series))
        title = f"{args.level} seed {args.seed}: {record['outcome']}"
        plot_trajectory(series, out / "trajectory.png", title)
        plot_modes(series, out / "modes.png", title)
        summary["recording"] = {"path": str(mcap), "messages": recorder.message_count,
                                "drops": recorder.total_drops()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    pt = f"{record['parking_time_s']:.1f} s" if record["parking_time_s"] is not None else "-"
    print(f"outcome: {record['outcome']}   parking time: {pt}   "
          f"pose error: {100 * record['final_pose_error']['position_m']:.1f} cm, "
          f"{record['final_pose_error']['heading_deg']:.1f} deg")
    if "mode_share" in summary:
        hz = lambda v: f"{v:.0f} Hz" if v else "-"  # noqa: E731
        print(f"mode share: IL {summary['mode_share']['il']:.0%}  CO {summary['mode_share']['co']:.0%}   "
              f"IL {hz(summary['il_hz'])}  CO {hz(summary['co_hz'])}")
    print(f"wrote {', '.join(sorted(p.name for p in out.iterdir() if p.is_file()))} in {out}{os.sep}")
    return 0 if record["outcome"] == "success" else 1


if __name__ == "__main__":
    sys.exit(main())
