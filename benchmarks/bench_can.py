"""CAN benchmark: codec us/frame, bridge tick cost, virtual-bus frames/s with zero loss, and
the stop latency after the last command over the virtual bus (bridge + ECU runners).

Run: .venv/bin/python benchmarks/bench_can.py [--frames N] [--stop-trials N]
     [--interface socketcan --channel vcan0]   (vcan: where the kernel has it, e.g. the HIL VM)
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


BUS = {"interface": "virtual", "channel": None}   # --interface/--channel (socketcan vcan0 in a VM)


def _bus(default_channel: str) -> dict:
    return {"interface": BUS["interface"], "channel": BUS["channel"] or default_channel}


def _send_paced(tx, payloads, rate_hz: float | None) -> float:
    """Send every payload, at ``rate_hz`` (None: as fast as the bus takes them); seconds taken."""
    t0 = time.perf_counter()
    for i, f in enumerate(payloads):
        if rate_hz is not None and i % 10 == 0:
            ahead = t0 + i / rate_hz - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
        tx.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
    return time.perf_counter() - t0


def bench_throughput(frames: int) -> None:
    """Send + receive + decode, paced at rising rates, then unpaced: the highest rate with no
    frame lost is the sustained zero-loss rate (a receiver that falls behind loses frames when
    its socket buffer fills)."""
    codec = CanCodec()
    best = 0.0
    for rate in (500.0, 1000.0, 2000.0, 4000.0, 8000.0, 16000.0, None):
        n = frames if rate is None else min(frames, int(rate * 2))
        payloads = [codec.encode("DRIVE_CMD", {"THROTTLE": (i % 100) / 100}, i) for i in range(n)]
        with can.Bus(**_bus("bench-tp")) as tx, can.Bus(**_bus("bench-tp")) as rxb:
            got = {"n": 0, "bad": 0}

            def reader():
                while got["n"] + got["bad"] < n:
                    msg = rxb.recv(1.0)
                    if msg is None:
                        return
                    ok = codec.decode(msg.arbitration_id, bytes(msg.data)).valid
                    got["n" if ok else "bad"] += 1
            th = threading.Thread(target=reader)
            th.start()
            dt = _send_paced(tx, payloads, rate)
            th.join()
        lost = n - got["n"]
        if lost == 0 and got["bad"] == 0:
            best = max(best, n / dt)
        print(f"{BUS['interface']} send+recv+decode {'unpaced' if rate is None else f'at {rate:5.0f}/s'}: "
              f"{n / dt:9.0f} frames/s, {n} sent, lost {lost}, bad {got['bad']}")
        if lost and rate is not None:
            break
    print(f"{BUS['interface']} sustained with zero loss: {best:.0f} frames/s "
          f"(500 kbit/s CAN carries ~4000 8-byte frames/s)")


def bench_stop_latency(trials: int, can_rates: str = "nominal") -> None:
    """Stop frame (ENABLE = 0) after the last command, with the gate ENABLED and DRIVE_CMD
    frames with ENABLE = 1 on the bus before it; trials where the car did not engage are
    counted, not timed."""
    from vehicle_bridge.rates import bridge_config, ecu_config

    cfg = BusConfig(**_bus("bench-stop"))
    lat, skipped, reasons = [], 0, {}
    with can.Bus(**_bus("bench-stop")) as listener, \
            EcuRunner(cfg, EcuCore(config=ecu_config(can_rates))) as ecu, \
            BridgeRunner(cfg, bridge_config(can_rates)) as br:
        end = time.monotonic() + 30
        while not br.vehicle_state().valid and time.monotonic() < end:
            time.sleep(0.01)
        drive_id = br.core.codec.frame_id("DRIVE_CMD")
        for _ in range(trials):
            br.enable(False)
            time.sleep(0.1)
            engaged = br.enable()
            for _ in range(10):
                br.submit_command(0.3, 0.0, 0.0)
                time.sleep(0.02)
            while listener.recv(0.0) is not None:
                pass
            br.submit_command(0.3, 0.0, 0.0)
            engaged = engaged and br.core.gate.state.name == "ENABLED"  # no stale stop in the warm-up
            t_last = time.monotonic()
            enabled_seen = False
            while time.monotonic() - t_last < 2.0:
                msg = listener.recv(0.5)
                if msg is None or msg.arbitration_id != drive_id:
                    continue
                if msg.data[6] & 1:
                    enabled_seen = True
                elif enabled_seen or engaged:
                    break
            if not (engaged and enabled_seen):
                skipped += 1
                continue
            lat.append(time.monotonic() - t_last)
            reason = br.core.gate.reason.name
            reasons[reason] = reasons.get(reason, 0) + 1
    if not lat:
        print(f"stop after last command: no trial engaged ({skipped} skipped)")
        return
    lat.sort()
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    print(f"stop after last command ({BUS['interface']}, {can_rates} rates)  p50 {statistics.median(lat) * 1e3:6.1f} ms, "
          f"p99 {p99 * 1e3:6.1f} ms, max {lat[-1] * 1e3:6.1f} ms over {len(lat)} trials, {skipped} not engaged; "
          f"stop reasons {reasons} (cmd_timeout 80 ms)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--stop-trials", type=int, default=20)
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--interface", default="virtual", help="python-can interface (socketcan for vcan0)")
    ap.add_argument("--channel", help="bus channel (default: a virtual channel per benchmark)")
    ap.add_argument("--can-rates", default="nominal", choices=("nominal", "hil"),
                    help="rate profile of the stop-latency runners (hil: the slow VM's, docs/hil.md)")
    args = ap.parse_args()
    BUS.update(interface=args.interface, channel=args.channel)
    logging.basicConfig(level=logging.ERROR)
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"python {platform.python_version()} | python-can {can.__version__}")
    print(f"bus: {args.interface} {args.channel or '(virtual channels)'}")
    bench_codec(args.n)
    bench_tick(args.n // 4)
    bench_throughput(args.frames)
    bench_stop_latency(args.stop_trials, args.can_rates)


if __name__ == "__main__":
    main()
