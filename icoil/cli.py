"""``icoil drive`` (the controller node) and ``icoil demo``.

``icoil demo`` is the main job: One lockstep parking episode in the twin, as a user would run
it: the embedded router (started here when none answers), the twin, the perception node and the
iCOIL controller (the shipped IL model, CO, HSA) as separate processes, every topic recorded to
``demo.mcap``, then the pictures and a summary. ``--mode co --boxes ground-truth`` runs CO on
the twin's ground truth instead."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

MODES = ("icoil", "il", "co")


def build_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args, add_zenoh_args

    p = argparse.ArgumentParser(prog="icoil drive", description=drive_main.__doc__)
    p.add_argument("--mode", default="icoil", choices=MODES,
                   help="icoil (IL and CO switched by HSA; the default), il or co alone")
    p.add_argument("--hsa-config", metavar="FILE.toml", help="HSA thresholds for --mode icoil "
                   "(default: icoil/config/icoil.toml, written by icoil calibrate)")
    p.add_argument("--no-shield", action="store_true",
                   help="--mode icoil without the safety check of IL's commands (the paper's rule alone)")
    p.add_argument("--ns", default="/twin", help="vehicle namespace: /twin, /car, ... (default /twin)")
    p.add_argument("--boxes", default="perception", choices=("perception", "ground-truth"),
                   help="obstacle boxes from `icoil perceive` (the default: what the car has) or from "
                        "the twin's ground truth")
    p.add_argument("--model", metavar="PATH",
                   help="IL checkpoint for --mode il (default: the shipped icoil/il/models/default.pt, "
                        "or $ICOIL_IL_MODEL)")
    p.add_argument("--actuation-delay", type=float, default=0.0, metavar="S",
                   help="CO: seconds from a state's stamp until the command acts on the car; the MPC "
                        "starts from the state predicted that far ahead (default 0: sim; the vcan HIL "
                        "run uses 0.1)")
    add_timing_args(p)
    p.add_argument("--frames", type=int, metavar="N", help="exit after N frames")
    p.add_argument("--inputs-wait", type=float, default=2.0, metavar="S",
                   help="wait this long for a frame's boxes on the same clock (default 2)")
    p.add_argument("--stats-out", metavar="FILE.json",
                   help="on exit, write per-episode mode share and IL/CO compute rates")
    add_zenoh_args(p)
    add_log_args(p)
    return p


def add_timing_args(p: argparse.ArgumentParser) -> None:
    """The controller's timing options, shared by ``icoil drive``, ``demo`` and ``bench``."""
    from icoil.controller_node import ControllerNodeConfig
    default = ControllerNodeConfig.answer_deadline_s or 0.0
    p.add_argument("--latency-compensation", action=argparse.BooleanOptionalAction,
                   default=ControllerNodeConfig.compensate_latency,
                   help="CO: add the measured compute latency (odometry in -> command out) to the "
                        "actuation delay it predicts over (default: on; docs/co.md \"Compute latency\")")
    p.add_argument("--answer-deadline", type=float, default=default, metavar="S",
                   help="a frame still undecided S seconds after its odometry arrived is answered with "
                        f"a brake, its late command dropped (default {default}; 0: no deadline; docs/co.md "
                        "\"Answer deadline\")")


def timing_drive_args(args) -> list[str]:
    """``icoil drive`` arguments for the timing options parsed by :func:`add_timing_args`."""
    from icoil.controller_node import ControllerNodeConfig
    out = [] if args.latency_compensation == ControllerNodeConfig.compensate_latency else \
        ["--latency-compensation" if args.latency_compensation else "--no-latency-compensation"]
    if args.answer_deadline != (ControllerNodeConfig.answer_deadline_s or 0.0):
        out += ["--answer-deadline", repr(float(args.answer_deadline))]
    return out


def answer_deadline(value: float) -> float | None:
    if not (math.isfinite(value) and value >= 0.0):
        raise SystemExit(f"--answer-deadline must be a number of seconds >= 0, not {value}")
    return float(value) if value > 0 else None


def _co_policy(actuation_delay_s: float):
    from icoil.co.controller import COConfig
    from icoil.co.node import COPolicy
    try:
        return COPolicy(COConfig(actuation_delay_s=actuation_delay_s), prebuild=True)
    except ValueError as exc:
        raise SystemExit(f"icoil drive: {exc}") from exc


def make_policy(mode: str, model: str | None = None, hsa_config: str | None = None,
                shield: bool = True, actuation_delay_s: float = 0.0):
    if mode == "co":
        return _co_policy(actuation_delay_s)
    if mode == "il":
        from icoil.il.errors import ILError
        from icoil.il.node import ILControllerPolicy
        try:
            return ILControllerPolicy(model)
        except ILError as exc:
            raise SystemExit(f"icoil drive: cannot load the IL model: {exc}") from exc
    if mode == "icoil":
        from icoil.icoil_policy import ICOILPolicy, load_hsa_config
        from icoil.il.errors import ILError
        try:
            from icoil.shield import ShieldConfig
            return ICOILPolicy(model, hsa=load_hsa_config(hsa_config), co=_co_policy(actuation_delay_s),
                               shield=ShieldConfig() if shield else None)
        except (ILError, FileNotFoundError, ValueError) as exc:
            raise SystemExit(f"icoil drive --mode icoil: {exc}") from exc
    raise SystemExit(f"icoil drive: mode {mode!r} is not available")


def drive_main(argv: list[str] | None = None) -> int:
    """Run the parking controller on the key space (it sees only the namespace's topics)."""
    args = build_parser().parse_args(argv)
    from keyspace.cli import session_config, setup_logging
    from keyspace.node import Node

    from icoil.controller_node import ControllerNode, ControllerNodeConfig

    setup_logging(args)
    if args.actuation_delay and args.mode == "il":
        raise SystemExit("icoil drive: --actuation-delay applies to CO (--mode co or icoil), not to --mode il")
    policy = make_policy(args.mode, args.model, args.hsa_config, shield=not args.no_shield,
                         actuation_delay_s=args.actuation_delay)
    cfg = ControllerNodeConfig(namespace=args.ns, boxes=args.boxes, inputs_wait_s=args.inputs_wait,
                               compensate_latency=args.latency_compensation,
                               answer_deadline_s=answer_deadline(args.answer_deadline))
    with Node(f"icoil_{args.mode}", args.ns, config=session_config(args)) as node:
        ctl = ControllerNode(node, policy, cfg)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: ctl.stop())
        worker = threading.Thread(target=ctl.run, kwargs={"max_frames": args.frames}, daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(0.2)
        ctl.end_episode()
    if args.stats_out:
        import json
        from pathlib import Path
        Path(args.stats_out).write_text(json.dumps([e.to_dict() for e in ctl.episodes], indent=1))
    return 0



def build_demo_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args, add_zenoh_args

    p = argparse.ArgumentParser(prog="icoil demo", description=demo_main.__doc__)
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
    add_timing_args(p)
    add_zenoh_args(p)
    add_log_args(p)
    return p


def _spawn(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", *args], **kw)


def demo_main(argv: list[str] | None = None) -> int:
    """Park the car once in the twin (router, twin, controller), record it, plot it."""
    args = build_demo_parser().parse_args(argv)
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
                procs.append(_spawn(["drive", "--mode", args.mode, "--ns", ns, "--boxes", args.boxes,
                                     *timing_drive_args(args), *zargs]))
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
