"""Key-space demonstration: publishers of several types through the embedded router, a
subscriber process decoding them. (``icoil demo`` runs this until the parking run lands.)"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from . import msgs, topics
from .cli import add_log_args, add_zenoh_args, session_config, setup_logging
from .node import Node
from .session import ensure_router

DEMO_TOPICS = (
    (topics.ODOM, None), (topics.CONTROL_CMD, None), (topics.CAMERA_IMAGE, "front"),
    (topics.GT_DETECTIONS, None), (topics.ICOIL_STATUS, None),
)


def _sample(spec, now: int, i: int):
    if spec is topics.ODOM:
        return msgs.odometry(now, 0.1 * i, 0.5, 0.0, 0.1, 0.0)
    if spec is topics.CONTROL_CMD:
        return msgs.vehicle_control(now, throttle=0.3, steer=-0.2, reverse=i % 2 == 1)
    if spec is topics.CAMERA_IMAGE:
        return msgs.image(np.full((120, 160, 3), 40 * i % 255, np.uint8), now, "front_camera_optical")
    if spec is topics.GT_DETECTIONS:
        return msgs.detection_array(now, "odom", [
            msgs.detection(now, "odom", -0.25, -0.42, 1.5708, 0.46, 0.29, "parked_car", 1.0, "car4")])
    status = msgs.T(spec.typename)
    return status(header=msgs.header(now), mode=status.MODE_CO, uncertainty=0.4, complexity=2.0e6,
                  ratio=0.4 / 2.0e6, lambda_threshold=1e-7, guard_frames_left=20 - i, entropy=0.5,
                  il_solve_time_s=0.001, co_solve_time_s=0.004, frame_stamp_ns=now, detail="demo")


def listen(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="icoil demo listen")
    p.add_argument("--ns", default=topics.TWIN_NS)
    p.add_argument("--count", type=int, default=3)
    p.add_argument("--timeout", type=float, default=15.0)
    add_zenoh_args(p)
    args = p.parse_args(argv)
    with Node("demo_listener", args.ns, config=session_config(args)) as node:
        subs = []
        for spec, cam in DEMO_TOPICS:
            def show(msg, info, name=spec.resolve(args.ns, cam)):
                print(f"[listener] {name} #{info.sequence} {summarize(msg)}", flush=True)
            subs.append(node.create_subscription(spec.resolve(args.ns, cam), spec.typename, show))
        print("[listener] ready", flush=True)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline and min(s.received for s in subs) < args.count:
            time.sleep(0.05)
        return 0 if min(s.received for s in subs) >= args.count else 1


def summarize(msg) -> str:
    t = msg.__msgtype__
    if t == "nav_msgs/msg/Odometry":
        x, y, yaw, v, _ = msgs.odometry_state(msg)
        return f"odom x={x:.2f} y={y:.2f} yaw={yaw:.2f} v={v:.2f}"
    if t == "sensor_msgs/msg/Image":
        return f"image {msg.width}x{msg.height} {msg.encoding} mean={msgs.image_array(msg).mean():.0f}"
    if t == "carla_msgs/msg/CarlaEgoVehicleControl":
        return f"cmd throttle={msg.throttle:.2f} steer={msg.steer:.2f} reverse={msg.reverse}"
    if t == "vision_msgs/msg/Detection2DArray":
        return f"{len(msg.detections)} boxes: " + ", ".join(
            f"{d.id} at ({d.bbox.center.position.x:.2f}, {d.bbox.center.position.y:.2f})" for d in msg.detections)
    return f"{t.split('/')[-1]} mode={msg.mode} ratio={msg.ratio:.2e} guard={msg.guard_frames_left}"


def zenoh_argv(args: argparse.Namespace) -> list[str]:
    """The Zenoh options of ``args`` as argv, to hand on to a child process."""
    out: list[str] = []
    if args.zenoh_config:
        out += ["--zenoh-config", args.zenoh_config]
    for ep in args.connect or ():
        out += ["--connect", ep]
    if args.zenoh_mode:
        out += ["--zenoh-mode", args.zenoh_mode]
    if args.domain is not None:
        out += ["--domain", str(args.domain)]
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the demonstration (router, publishers, a subscriber process)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["listen"]:
        return listen(argv[1:])
    p = argparse.ArgumentParser(prog="icoil demo", description=main.__doc__)
    p.add_argument("--ns", default=topics.TWIN_NS)
    p.add_argument("--count", type=int, default=3)
    p.add_argument("--out", default="out", help="output folder")
    add_zenoh_args(p)
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)
    cfg = session_config(args)
    with ensure_router(cfg) as router:
        if router is not None:
            print(f"started the embedded router on {cfg.router_endpoint()}")
        fwd = ["--ns", args.ns, "--count", str(args.count), *zenoh_argv(args)]
        listener = subprocess.Popen([sys.executable, "-m", "keyspace.demo", "listen", *fwd],
                                    stdout=subprocess.PIPE, text=True)
        try:
            assert listener.stdout is not None
            line = listener.stdout.readline()
            print(line, end="")
            with Node("demo_talker", args.ns, config=cfg) as node:
                pubs = [(spec, node.create_publisher(spec.resolve(args.ns, cam), spec.typename, spec.qos))
                        for spec, cam in DEMO_TOPICS]
                time.sleep(0.5)  # discovery
                for i in range(args.count + 2):
                    now = time.time_ns()
                    for spec, pub in pubs:
                        pub.publish(_sample(spec, now, i), now)
                    time.sleep(0.2)
                    if listener.poll() is not None:
                        break
            for line in listener.stdout:
                print(line, end="")
            rc = listener.wait(timeout=20)
        finally:
            if listener.poll() is None:
                listener.kill()
    print("demo ok" if rc == 0 else "demo: the listener did not receive every topic")
    return rc


if __name__ == "__main__":
    sys.exit(main())
