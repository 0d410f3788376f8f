"""``icoil demo``: the main job. One lockstep parking episode in the twin, as a user would run
it: the embedded router (started here when none answers), the twin, the perception node and the
iCOIL controller (the shipped IL model, CO, HSA) as separate processes, every topic recorded to
``demo.mcap``, then the pictures and a summary. ``--mode co --boxes ground-truth`` runs CO on
the twin's ground truth instead."""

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
    p.add_argument("--mode", default="icoil", choices=("icoil", "il", "co"),
                   help="controller mode (default icoil: IL and CO switched by HSA)")
    p.add_argument("--boxes", default="perception", choices=("perception", "ground-truth"),
                   help="obstacle boxes for CO: perception (default: cameras -> BEV -> detector) "
                        "or the twin's ground truth")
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
    needs_perception = args.boxes == "perception" or args.mode in ("icoil", "il")
    if needs_perception and args.no_cameras:
        print(f"icoil demo: --no-cameras leaves perception blind; mode {args.mode} with boxes {args.boxes} "
              "needs the cameras (use --mode co --boxes ground-truth --no-cameras)", file=sys.stderr)
        return 2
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
                if needs_perception:  # CO's boxes, or the BEV that IL reads
                    procs.append(_spawn(["perceive", "--ns", ns, *zargs]))
                procs.append(_spawn(["drive", "--mode", args.mode, "--ns", ns, "--boxes", args.boxes, *zargs]))
                # the twin starts when the controller (and perception) listen: the task of frame 0
                # would be lost to a controller still loading its model
                from keyspace import topics
                from keyspace.graph import wait_for_endpoints
                from keyspace.keys import EntityKind

                wanted = [(EntityKind.SUBSCRIPTION, topics.PARKING_TASK.resolve(ns)),
                          (EntityKind.PUBLISHER, topics.CONTROL_CMD.resolve(ns))]
                if needs_perception:
                    wanted.append((EntityKind.PUBLISHER, topics.BEV_IMAGE.resolve(ns)))
                missing = wait_for_endpoints(rec_node.session, cfg.domain_id, wanted, 120.0,
                                             alive=lambda: all(p.poll() is None for p in procs))
                if missing:
                    print(f"icoil demo: the controller did not come up ({', '.join(t for _, t in missing)} "
                          "missing)", file=sys.stderr)
                    return 2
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
