"""``icoil bridge`` (the vehicle bridge on the key space), ``icoil ecu`` (the car-side ECU
emulator on a CAN bus, driving a kinematic plant or the twin's car) and ``icoil hil`` (one
parking episode over vcan, :mod:`vehicle_bridge.hil`)."""

from __future__ import annotations

import argparse
import sys
import time


def _add_bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN bus")
    g.add_argument("--interface", default="socketcan", choices=("socketcan", "virtual", "slcan"),
                   help="python-can interface (default socketcan)")
    g.add_argument("--channel", default="can0", help="vcan0, can0, /dev/ttyACM0, or a virtual bus name")
    g.add_argument("--bitrate", type=int, default=500_000, metavar="BPS", help="slcan only (default 500000)")


def _bus_config(args: argparse.Namespace):
    from .bus import BusConfig

    return BusConfig(interface=args.interface, channel=args.channel, bitrate_bps=args.bitrate)


def _common(p: argparse.ArgumentParser) -> None:
    from keyspace.cli import add_log_args, add_zenoh_args

    p.add_argument("--ns", default="/car", help="vehicle namespace (default /car)")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    p.add_argument("--ready-file", metavar="FILE", help="write this file once running (launchers wait on it)")
    p.add_argument("--timeout-scale", type=float, default=1.0, metavar="K",
                   help="multiply every safety timeout by K >= 1 (HIL in a software-emulated VM only; "
                        "the car itself runs at 1)")
    p.add_argument("--can-rates", default="nominal", choices=("nominal", "hil"),
                   help="frame rates: the DBC's (nominal) or the HIL profile (20 Hz drive and feedback, "
                        "1 Hz battery/faults; docs/hil.md); the bridge and the ECU must agree")
    add_zenoh_args(p)
    add_log_args(p)


def _ready(path: str | None) -> None:
    if path:
        from pathlib import Path

        Path(path).write_text(f"{time.time_ns()}\n")


def scaled_bridge_config(scale: float, profile: str = "nominal", **kw):
    """BridgeConfig of a CAN rate profile with every timeout x ``scale`` (rates.py)."""
    from .rates import bridge_config

    return bridge_config(profile, scale, **kw)


def scaled_ecu_config(scale: float, profile: str = "nominal"):
    """EcuConfig of a CAN rate profile with every timeout x ``scale`` (rates.py)."""
    from .rates import ecu_config

    return ecu_config(profile, scale)


def bridge_main(argv: list[str] | None = None) -> int:
    """The vehicle bridge: key-space commands through the safety gate to CAN; CAN feedback to
    odometry, vehicle status and diagnostics."""
    p = argparse.ArgumentParser(prog="icoil bridge", description=bridge_main.__doc__)
    _add_bus_args(p)
    p.add_argument("--auto-enable", action="store_true",
                   help="engage on the first fresh command from a live controller (HIL runs); "
                        "re-engage after a stale-command stop, never after a fault or e-stop")
    p.add_argument("--publish-frames", action="store_true", help="raw frames on <ns>/can/rx and <ns>/can/tx")
    p.add_argument("--odom-rate", type=float, default=50.0, metavar="HZ", help="odometry rate (default 50)")
    p.add_argument("--status-rate", type=float, default=20.0, metavar="HZ",
                   help="<ns>/vehicle/status rate (default 20)")
    p.add_argument("--no-liveliness", action="store_true", help="do not watch the controller's liveliness")
    p.add_argument("--yaw-source", default="steer", choices=("steer", "gyro", "wheels"))
    _common(p)
    args = p.parse_args(argv)
    from keyspace.cli import StopFlag, session_config, setup_logging
    from keyspace.node import Node

    from .errors import VehicleBridgeError
    from .node import BridgeNode, BridgeNodeConfig, TappedBridgeCore
    from .runner import BridgeRunner

    setup_logging(args)
    stop = StopFlag()
    cfg = BridgeNodeConfig(namespace=args.ns, auto_enable=args.auto_enable, publish_frames=args.publish_frames,
                           watch_liveliness=not args.no_liveliness, odom_rate_hz=args.odom_rate,
                           status_rate_hz=args.status_rate, odom_on_frame=args.can_rates != "nominal")
    bcfg = scaled_bridge_config(args.timeout_scale, args.can_rates, yaw_source=args.yaw_source)
    core = TappedBridgeCore(bcfg) if args.publish_frames else None
    try:
        runner = BridgeRunner(_bus_config(args), bcfg, core=core)
        runner.start()
    except VehicleBridgeError as exc:
        print(f"icoil bridge: {exc}", file=sys.stderr)
        return 1
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        with Node("vehicle_bridge", args.ns, config=session_config(args)) as node:
            bridge = BridgeNode(runner, node, cfg)
            _ready(args.ready_file)
            try:
                bridge.run(lambda: stop.is_set() or (end is not None and time.monotonic() > end))
            finally:
                bridge.close()
                print(f"icoil bridge: {bridge.diagnostics()}", file=sys.stderr, flush=True)
    finally:
        runner.stop()
    return 0 if runner.loop_errors == 0 else 1


def ecu_main(argv: list[str] | None = None) -> int:
    """The car-side ECU emulator on a CAN bus: silent until enabled, stops on a lost heartbeat,
    drives a kinematic plant or the twin's car (--plant twin, over the key space)."""
    p = argparse.ArgumentParser(prog="icoil ecu", description=ecu_main.__doc__)
    _add_bus_args(p)
    p.add_argument("--plant", default="kinematic", choices=("kinematic", "twin"))
    p.add_argument("--pose", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "YAW"),
                   help="kinematic plant: start pose in odom (m, m, rad)")
    _common(p)
    args = p.parse_args(argv)
    from keyspace.cli import StopFlag, session_config, setup_logging
    from keyspace.node import Node

    from .ecu import EcuCore, EcuRunner
    from .errors import VehicleBridgeError
    from .plant import KinematicPlant

    setup_logging(args)
    stop = StopFlag()
    end = None if args.duration is None else time.monotonic() + args.duration
    node = None
    try:
        if args.plant == "twin":
            from .twin_plant import KeyspacePlant

            node = Node("ecu", args.ns, config=session_config(args))
            plant = KeyspacePlant(node, args.ns)
        else:
            plant = KinematicPlant(x_m=args.pose[0], y_m=args.pose[1], yaw_rad=args.pose[2])
        core = EcuCore(plant, scaled_ecu_config(args.timeout_scale, args.can_rates))
        runner = EcuRunner(_bus_config(args), core)
        runner.start()
        if args.plant == "twin" and core.config.feedback_on_state:
            def fresh_state() -> None:
                runner.call(core.on_plant_state)
                runner.poke()

            plant.on_new_state = fresh_state
    except VehicleBridgeError as exc:
        print(f"icoil ecu: {exc}", file=sys.stderr)
        if node is not None:
            node.close()
        return 1
    try:
        _ready(args.ready_file)
        while not stop.is_set() and runner.running and (end is None or time.monotonic() < end):
            stop.wait(0.1)
    finally:
        runner.stop()
        if node is not None:
            node.close()
    return 0 if runner.loop_errors == 0 else 1


def hil_main(argv: list[str] | None = None) -> int:
    """Run one HIL parking episode over vcan (see vehicle_bridge/hil.py and docs/hil.md)."""
    import logging

    from . import hil

    args = hil.build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        rc, record = hil.run(args)
    except hil.HILError as exc:
        print(f"icoil hil: {exc}", file=sys.stderr)
        return exc.code
    if record is not None:
        h = record["hil"]
        pt = record.get("parking_time_s")
        err = record.get("final_pose_error", {}).get("position_m")
        print(f"hil {h['where']} {args.level} seed {args.seed}: {record['outcome']} parking time "
              f"{pt if pt is None else round(pt, 1)} s; position error {err if err is None else round(err, 3)} m "
              f"(bridge odometry: {h.get('odom_position_error_m')} m); timings {h['timings']}; "
              f"loop latency ms {h['loop_latency_ms']}", flush=True)
    return rc
