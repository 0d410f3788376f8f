"""Key-space benchmark: two processes on loopback through the embedded router.

    python benchmarks/bench_keyspace.py [--pings 2000] [--image-seconds 5]

Prints the machine, then:
  * small message (std_msgs/String, 64 B payload) round trip p50/p99 (ping -> echo -> pong);
  * 640x480 RGB sensor_msgs/Image one-way latency p50/p99 (source time in the attachment to
    receive time in the other process) and messages/s delivered, publisher at full speed;
  * CDR serialization and deserialization cost per message type.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from keyspace import msgs, types  # noqa: E402
from keyspace.node import Node  # noqa: E402
from keyspace.session import EmbeddedRouter, SessionConfig  # noqa: E402

IMAGE_SHAPE = (480, 640, 3)


def machine() -> str:
    from importlib.metadata import version
    return (f"{platform.platform()} | {platform.processor() or platform.machine()} | "
            f"{os.cpu_count()} cpus | Python {platform.python_version()} | eclipse-zenoh {version('eclipse-zenoh')}")


def peer(endpoint: str, image_seconds: float) -> int:
    """The second process: echo pings, time images, report JSON on stdout."""
    cfg = SessionConfig(connect=(endpoint,))
    lat: list[int] = []
    with Node("bench_peer", "/bench", config=cfg) as node:
        pong = node.create_publisher("pong", "std_msgs/msg/String")
        node.create_subscription("ping", "std_msgs/msg/String",
                                 lambda m, i: pong.publish(m, i.source_time_ns))
        node.create_subscription("image", "sensor_msgs/msg/Image",
                                 lambda m, i: lat.append(i.receive_time_ns - i.source_time_ns))
        done = node.create_subscription("done", "std_msgs/msg/String")
        print("ready", flush=True)
        done.wait(timeout_s=600)
    print(json.dumps({"image_latency_ns": lat}), flush=True)
    return 0


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if len(values) else float("nan")


def bench_serialization(repeat: int = 2000) -> list[tuple[str, int, float, float]]:
    now = time.time_ns()
    img = msgs.image(np.random.default_rng(0).integers(0, 255, IMAGE_SHAPE, dtype=np.uint8), now, "cam")
    bev = msgs.image(np.zeros((64, 64, 3), np.uint8), now, "base_link")
    dets = msgs.detection_array(now, "odom", [
        msgs.detection(now, "odom", i * 0.1, 0.5, 0.1, 0.46, 0.29, "parked_car", 1.0, f"obj{i}")
        for i in range(10)])
    cs = msgs.T("icoil_msgs/msg/ControllerStatus")
    samples = [
        msgs.vehicle_control(now, 0.3, -0.1, 0.0),
        msgs.odometry(now, 1, 2, 0.3, 0.2, 0.01),
        dets,
        cs(header=msgs.header(now), mode=1, uncertainty=0.1, complexity=1.0, ratio=0.1,
           lambda_threshold=0.2, guard_frames_left=3, entropy=0.2, il_solve_time_s=0.001,
           co_solve_time_s=0.004, frame_stamp_ns=now, expected_latency_ns=20_000_000,
           latency_ns=21_000_000, detail=""),
        bev, img,
    ]
    rows = []
    for msg in samples:
        t = msg.__msgtype__
        n = repeat if msg is not img else max(50, repeat // 20)
        t0 = time.perf_counter()
        for _ in range(n):
            data = types.serialize(msg)
        ser = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            types.deserialize(data, t)
        de = (time.perf_counter() - t0) / n
        label = t + (" 640x480 rgb8" if msg is img else " 64x64 rgb8" if msg is bev else "")
        rows.append((label, len(data), ser * 1e6, de * 1e6))
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pings", type=int, default=2000)
    p.add_argument("--image-seconds", type=float, default=5.0)
    p.add_argument("--peer", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.peer:
        return peer(args.peer, args.image_seconds)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    print(f"machine: {machine()}")
    with EmbeddedRouter(listen=(endpoint,)):
        child = subprocess.Popen([sys.executable, __file__, "--peer", endpoint,
                                  "--image-seconds", str(args.image_seconds)],
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        cfg = SessionConfig(connect=(endpoint,))
        with Node("bench", "/bench", config=cfg) as node:
            ping = node.create_publisher("ping", "std_msgs/msg/String")
            pong = node.create_subscription("pong", "std_msgs/msg/String")
            image = node.create_publisher("image", "sensor_msgs/msg/Image")
            done = node.create_publisher("done", "std_msgs/msg/String")
            time.sleep(1.0)
            payload = msgs.string("x" * 56)  # 64 bytes of CDR payload with the header and length
            rtts = []
            for _ in range(args.pings):
                before = pong.received
                t0 = time.perf_counter_ns()
                ping.publish(payload)
                if pong.wait(2.0, after=before) is None:
                    continue
                rtts.append(time.perf_counter_ns() - t0)
            frame = np.random.default_rng(1).integers(0, 255, IMAGE_SHAPE, dtype=np.uint8)
            sent = 0
            t_end = time.perf_counter() + args.image_seconds
            t_start = time.perf_counter()
            while time.perf_counter() < t_end:
                now = time.time_ns()
                image.publish(msgs.image(frame, now, "cam"), now)
                sent += 1
            elapsed = time.perf_counter() - t_start
            time.sleep(0.5)
            done.publish(msgs.string("done"))
            out = child.stdout.read()
            child.wait(timeout=30)
        report = json.loads(out.strip().splitlines()[-1])
    lat = report["image_latency_ns"]
    print(f"\nsmall message round trip ({len(types.serialize(payload))} B CDR), {len(rtts)} of {args.pings}:")
    print(f"  p50 {pct(rtts, 50) / 1e3:8.1f} us   p99 {pct(rtts, 99) / 1e3:8.1f} us")
    print(f"\n640x480 rgb8 Image ({IMAGE_SHAPE[0] * IMAGE_SHAPE[1] * 3 / 1e3:.0f} kB), publisher at full speed "
          f"for {elapsed:.1f} s:")
    print(f"  sent {sent} ({sent / elapsed:.0f} msg/s), received {len(lat)} ({len(lat) / elapsed:.0f} msg/s, "
          f"{len(lat) * IMAGE_SHAPE[0] * IMAGE_SHAPE[1] * 3 / elapsed / 1e6:.0f} MB/s)")
    print(f"  one-way latency p50 {pct(lat, 50) / 1e6:.2f} ms   p99 {pct(lat, 99) / 1e6:.2f} ms")
    print("\nCDR cost per message (this process, one core):")
    print(f"  {'type':<52} {'bytes':>8} {'serialize us':>13} {'deserialize us':>15}")
    for name, size, ser, de in bench_serialization():
        print(f"  {name:<52} {size:>8} {ser:>13.1f} {de:>15.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
