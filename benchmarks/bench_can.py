"""CAN benchmark: codec us/frame, bridge tick cost, virtual-bus frames/s with zero loss, and
the stop latency after the last command over the virtual bus (bridge + ECU runners).

Run: .venv/bin/python benchmarks/bench_can.py [--frames N] [--stop-trials N]
"""

from __future__ import annotations

import argparse
import logging
import platform
import statistics
import threading
import time

import can

from vehicle_bridge import BridgeCore, BridgeRunner, BusConfig, CanCodec, EcuCore, EcuRunner


def per_call_us(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def bench_codec(n: int) -> None:
    codec = CanCodec()
    sig = {"THROTTLE": 0.5, "BRAKE": 0.0, "STEER_ANGLE_CMD": -0.3, "ENABLE": 1}
    frame = codec.encode("DRIVE_CMD", sig, 1)
    print(f"encode DRIVE_CMD         {per_call_us(lambda: codec.encode('DRIVE_CMD', sig, 1), n):7.2f} us/frame")
    print(f"decode+verify DRIVE_CMD  {per_call_us(lambda: codec.decode(*frame), n):7.2f} us/frame")


def bench_tick(n: int) -> None:
    bridge, ecu = BridgeCore(), EcuCore()
    now = 0
    for _ in range(300):  # 0.3 s warm-up of the closed pair so the gate can be enabled
        now += 1_000_000
        for f in bridge.tick(now) if now >= bridge.next_deadline_ns() else []:
            ecu.on_can_frame(now, *f)
        for f in ecu.tick(now) if now >= ecu.next_deadline_ns() else []:
            bridge.on_can_frame(now, *f)
    bridge.on_enable(now, True)
    state = {"now": now}

    def one():
        state["now"] += 20_000_000
        bridge.on_command(state["now"], 0.4, 0.1, 0.0)
        bridge.tick(state["now"])
    print(f"bridge command+tick      {per_call_us(one, n):7.2f} us (DRIVE_CMD + heartbeat due)")
    rx = ecu.tick(now + 100_000_000)
    def feed():
        for f in rx:
            bridge.on_can_frame(now, *f)
    print(f"bridge on_can_frame      {per_call_us(feed, n) / max(1, len(rx)):7.2f} us/frame")


def bench_throughput(frames: int) -> None:
    codec = CanCodec()
    payloads = [codec.encode("DRIVE_CMD", {"THROTTLE": (i % 100) / 100}, i) for i in range(frames)]
    with can.Bus(interface="virtual", channel="bench-tp") as tx, \
            can.Bus(interface="virtual", channel="bench-tp") as rxb:
        got = {"n": 0, "bad": 0}

        def reader():
            while got["n"] + got["bad"] < frames:
                msg = rxb.recv(1.0)
                if msg is None:
                    return
                ok = codec.decode(msg.arbitration_id, bytes(msg.data)).valid
                got["n" if ok else "bad"] += 1
        th = threading.Thread(target=reader)
        th.start()
        t0 = time.perf_counter()
        for f in payloads:
            tx.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        th.join()
        dt = time.perf_counter() - t0
    lost = frames - got["n"]
    print(f"virtual bus send+recv+decode {frames / dt:9.0f} frames/s, {frames} sent, lost {lost}, "
          f"bad {got['bad']} (500 kbit/s CAN carries ~4000 8-byte frames/s)")


def bench_stop_latency(trials: int) -> None:
    cfg = BusConfig(interface="virtual", channel="bench-stop")
    lat = []
    with can.Bus(interface="virtual", channel="bench-stop") as listener, \
            EcuRunner(cfg) as ecu, BridgeRunner(cfg) as br:
        while not br.vehicle_state().valid:
            time.sleep(0.01)
        drive_id = br.core.codec.frame_id("DRIVE_CMD")
        for _ in range(trials):
            br.enable()
            for _ in range(6):
                br.submit_command(0.3, 0.0, 0.0)
                time.sleep(0.05)
            while listener.recv(0.0) is not None:
                pass
            br.submit_command(0.3, 0.0, 0.0)
            t_last = time.monotonic()
            while True:
                msg = listener.recv(0.5)
                if msg is not None and msg.arbitration_id == drive_id and not msg.data[6] & 1:
                    lat.append(time.monotonic() - t_last)
                    break
    lat.sort()
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    print(f"stop after last command  p50 {statistics.median(lat) * 1e3:6.1f} ms, p99 {p99 * 1e3:6.1f} ms, "
          f"max {lat[-1] * 1e3:6.1f} ms over {trials} trials (cmd_timeout 80 ms)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--stop-trials", type=int, default=20)
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"python {platform.python_version()} | python-can {can.__version__}")
    bench_codec(args.n)
    bench_tick(args.n // 4)
    bench_throughput(args.frames)
    bench_stop_latency(args.stop_trials)


if __name__ == "__main__":
    main()
