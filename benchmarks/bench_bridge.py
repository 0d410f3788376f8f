"""Bridge-on-the-key-space benchmark (virtual bus, one process, an in-process router):

* latency from a command published on Zenoh to the DRIVE_CMD frame carrying it on the bus
  (includes waiting for the bridge's 50 Hz tick: the frame is never sent on command arrival);
* frames/s from the bus to ``<ns>/can/rx`` on Zenoh with zero loss (``--publish-frames``).

Run: .venv/bin/python benchmarks/bench_bridge.py [--samples N] [--interface socketcan --channel vcan0]
"""

from __future__ import annotations

import argparse
import logging
import platform
import random
import socket
import statistics
import threading
import time

import can

from keyspace import msgs, topics
from keyspace.node import Node
from keyspace.session import EmbeddedRouter, SessionConfig
from vehicle_bridge import BusConfig, CanCodec, EcuCore, EcuRunner
from vehicle_bridge.node import BridgeNode, BridgeNodeConfig, TappedBridgeCore
from vehicle_bridge.rates import bridge_config, ecu_config
from vehicle_bridge.runner import BridgeRunner

NS = "/car"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--interface", default="virtual", help="python-can interface (socketcan for vcan0)")
    ap.add_argument("--channel", default="bench-bridge", help="bus channel (vcan0 with socketcan)")
    ap.add_argument("--can-rates", default="nominal", choices=("nominal", "hil"),
                    help="rate profile of the bridge and the ECU (hil: the slow VM's, docs/hil.md)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    print(f"machine: {platform.machine()} {platform.processor() or ''} {platform.system()} {platform.release()}, "
          f"python {platform.python_version()}")
    ep = f"tcp/127.0.0.1:{_port()}"
    zc = SessionConfig(connect=(ep,))
    bus = BusConfig(interface=args.interface, channel=args.channel)
    print(f"bus: {bus.interface} {bus.channel}, {args.can_rates} rates")
    codec = CanCodec()
    drive_id = codec.frame_id("DRIVE_CMD")
    with EmbeddedRouter(listen=(ep,)):
        ecu = EcuRunner(bus, EcuCore(config=ecu_config(args.can_rates))).start()
        bcfg = bridge_config(args.can_rates)
        core = TappedBridgeCore(bcfg, maxlen=1 << 16)
        runner = BridgeRunner(bus, core=core).start()
        stop = threading.Event()
        try:
            with Node("vehicle_bridge", NS, config=zc) as bn, Node("bench", NS, config=zc) as cn:
                bridge = BridgeNode(runner, bn, BridgeNodeConfig(namespace=NS, auto_enable=True, publish_frames=True,
                                                                 odom_on_frame=args.can_rates != "nominal"))
                spin = threading.Thread(target=bridge.run, args=(stop.is_set,), daemon=True)
                spin.start()
                cmd = cn.create_publisher(topics.CONTROL_CMD.resolve(NS), topics.CONTROL_CMD.typename)
                time.sleep(0.5)
                listener = can.Bus(interface=bus.interface, channel=bus.channel)
                try:
                    lat = latency(cmd, listener, codec, drive_id, args.samples)
                finally:
                    listener.shutdown()
                wait = "sent on arrival" if bcfg.drive_on_command else "the 50 Hz tick adds 0-20 ms"
                if lat:
                    print(f"command on Zenoh -> DRIVE_CMD on the bus: p50 {pct(lat, .5):.1f} ms, p99 {pct(lat, .99):.1f} ms,"
                          f" max {max(lat):.1f} ms (n={len(lat)} of {args.samples}; {wait})")
                else:
                    print(f"command on Zenoh -> DRIVE_CMD on the bus: no sample (gate {runner.core.gate.state.name}, "
                          f"{runner.core.gate.reason.name})")
                throughput(cn, bus, codec)
        finally:
            stop.set()
            runner.stop()
            ecu.stop()


def latency(cmd, listener, codec, drive_id, n):
    out = []
    value = 0.30
    for i in range(n):
        value = 0.35 if value == 0.30 else 0.30  # within the per-frame rise limit
        time.sleep(random.uniform(0.02, 0.04))
        while listener.recv(0) is not None:
            pass
        t0 = time.perf_counter()
        cmd.publish(msgs.vehicle_control(time.time_ns(), throttle=value))
        end = t0 + 0.5
        while time.perf_counter() < end:
            m = listener.recv(0.1)
            if m is not None and m.arbitration_id == drive_id:
                sig = codec.decode(drive_id, bytes(m.data)).signals
                if sig["ENABLE"] > 0.5 and abs(sig["THROTTLE"] - value) < 1e-3:
                    out.append((time.perf_counter() - t0) * 1e3)
                    break
    return out


def throughput(cn, bus, codec):
    got = []
    cn.create_subscription(topics.CAN_RX.resolve(NS), topics.CAN_RX.typename, lambda m, i: got.append(m.id))
    sender = can.Bus(interface=bus.interface, channel=bus.channel)
    frame_id, data = codec.encode("BATTERY", {"VOLTAGE": 7.4, "CURRENT": 0.5, "STATE_OF_CHARGE": 0.9}, 0)
    try:
        best = 0
        for rate in (100, 200, 500, 1000, 2000, 4000, 8000, 16000):
            time.sleep(0.3)
            got.clear()
            n = rate  # one second
            t0 = time.perf_counter()
            for k in range(n):
                if k % 10 == 0:  # sleep, not spin, when ahead: a spinning sender starves a 1-CPU VM's bridge
                    ahead = t0 + k / rate - time.perf_counter()
                    if ahead > 0:
                        time.sleep(ahead)
                sender.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))
            time.sleep(1.0)
            ours = sum(1 for i in got if i == 0x7F0)
            print(f"bus -> {NS}/can/rx at {rate:5d} frames/s: {ours}/{n} delivered ({n - ours} lost)")
            if ours != n:
                break
            best = rate
        print(f"sustained with zero loss: {best} frames/s (a 500 kbit/s bus carries about 4000)")
    finally:
        sender.shutdown()


if __name__ == "__main__":
    main()
