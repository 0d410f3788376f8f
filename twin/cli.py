"""``icoil twin``: the PyBullet twin as a node on the key space."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    from keyspace.cli import add_log_args, add_zenoh_args

    p = argparse.ArgumentParser(
        prog="icoil twin", description="Run parking episodes of the PyBullet twin on the key space. "
        "Exit 0 when every episode parks, 1 on a collision or timeout.")
    p.add_argument("--level", default="normal", choices=("easy", "normal", "hard", "sensitivity"))
    p.add_argument("--seed", type=int, default=0, help="first episode's seed (default 0)")
    p.add_argument("--episodes", type=int, default=1, help="episodes, seeds seed..seed+N-1 (default 1)")
    p.add_argument("--start", default="random", choices=("close", "remote", "random"))
    p.add_argument("--n-obstacles", type=int, help="parked cars (sensitivity level)")
    p.add_argument("--n-moving", type=int, help="pedestrians (sensitivity level)")
    p.add_argument("--ns", default="/twin", help="vehicle namespace (default /twin)")
    p.add_argument("--lockstep", action="store_true",
                   help="step only when the frame's command has arrived (default: real time)")
    p.add_argument("--compute-latency", default="measured", choices=("measured", "zero"),
                   help="lockstep: a command takes effect after its measured compute time (default), "
                        "or at the frame boundary (bit-exact runs)")
    p.add_argument("--command-wait", type=float, default=10.0, metavar="S",
                   help="lockstep: wall seconds to wait for a frame's command before going on")
    p.add_argument("--timeout", type=float, metavar="S", help="episode timeout in sim seconds (default 60)")
    p.add_argument("--no-cameras", action="store_true", help="publish no camera images (ground-truth runs)")
    p.add_argument("--segmentation", action="store_true", help="also publish segmentation masks")
    p.add_argument("--out", metavar="FILE.json", help="write the episode record (a list for --episodes > 1)")
    p.add_argument("--progress", action="store_true", help="show a progress bar of sim time")
    p.add_argument("--plant", action="store_true",
                   help="plant mode (HIL): the car obeys <ns>/plant/actuation from `icoil ecu --plant twin`, "
                        "reports <ns>/plant/state, and leaves <ns>/odom to the bridge (real time only)")
    add_zenoh_args(p)
    add_log_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the digital twin: parking episodes on the key space."""
    args = build_parser().parse_args(argv)
    from keyspace.cli import session_config, setup_logging
    from keyspace.node import Node

    from twin.config import TwinConfig
    from twin.node import TwinNode, TwinNodeConfig
    from twin.scenarios import make_scenario
    from twin.sim import TwinSim

    setup_logging(args)
    if args.plant and args.lockstep:
        print("icoil twin: --plant runs in real time; drop --lockstep", file=sys.stderr)
        return 2
    config = TwinConfig()
    if args.timeout:
        config = config.override("judge", timeout_s=args.timeout)
    node_cfg = TwinNodeConfig(namespace=args.ns, lockstep=args.lockstep, compute_latency=args.compute_latency,
                              command_wait_s=args.command_wait, cameras=not args.no_cameras,
                              segmentation=args.segmentation)
    records = []
    with Node("twin", args.ns, config=session_config(args)) as node, TwinSim(config) as sim:
        if args.plant:
            from twin.plant import PlantTwinNode
            twin = PlantTwinNode(sim, node, node_cfg)
        else:
            twin = TwinNode(sim, node, node_cfg)
        import signal
        signal.signal(signal.SIGTERM, lambda *_: setattr(twin, "stop_requested", True))
        for seed in range(args.seed, args.seed + args.episodes):
            kw = {}
            if args.level == "sensitivity":
                kw = {"n_obstacles": args.n_obstacles, "n_moving": args.n_moving}
            scenario = make_scenario(args.level, seed, start=args.start, config=config, **kw)
            bar = None
            if args.progress:
                from tqdm import tqdm
                bar = tqdm(total=config.judge.timeout_s, unit="sim s", desc=f"seed {seed}", file=sys.stderr,
                           bar_format="{desc}: {n:.1f}/{total:.0f} sim s |{bar}| {elapsed}", mininterval=1.0)
            on_frame = (lambda st: bar.update(st.sim_time_s - bar.n)) if bar else None
            try:
                record = twin.run_episode(scenario, on_frame)
            except KeyboardInterrupt:
                print("interrupted", file=sys.stderr)
                return 130
            finally:
                if bar:
                    bar.close()
            records.append(record.to_dict())
            pt = f"{record.parking_time_s:.1f} s" if record.parking_time_s is not None else "-"
            print(f"seed {seed} {args.level}: {record.outcome} parking time {pt} "
                  f"pose error {record.position_error_m * 100:.1f} cm {record.heading_error_deg:.1f} deg",
                  flush=True)
            if twin.stop_requested:
                break
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(records[0] if len(records) == 1 else records, indent=2))
    return 0 if records and all(r["outcome"] == "success" for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
