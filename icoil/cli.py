"""``icoil drive``: the controller node."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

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
    p.add_argument("--frames", type=int, metavar="N", help="exit after N frames")
    p.add_argument("--inputs-wait", type=float, default=2.0, metavar="S",
                   help="wait this long for a frame's boxes on the same clock (default 2)")
    p.add_argument("--stats-out", metavar="FILE.json",
                   help="on exit, write per-episode mode share and IL/CO compute rates")
    add_zenoh_args(p)
    add_log_args(p)
    return p


def make_policy(mode: str, model: str | None = None, hsa_config: str | None = None,
                shield: bool = True):
    if mode == "co":
        from icoil.co.node import COPolicy
        return COPolicy(prebuild=True)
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
            from icoil.co.node import COPolicy
            from icoil.shield import ShieldConfig
            return ICOILPolicy(model, hsa=load_hsa_config(hsa_config), co=COPolicy(prebuild=True),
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
    policy = make_policy(args.mode, args.model, args.hsa_config, shield=not args.no_shield)
    cfg = ControllerNodeConfig(namespace=args.ns, boxes=args.boxes, inputs_wait_s=args.inputs_wait)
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


if __name__ == "__main__":
    sys.exit(drive_main())
