"""Twin core speed: physics steps/s, control frames/s (no rendering), surround frames/s.

Run: .venv/bin/python benchmarks/bench_twin.py [--frames N] [--renders N]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import time

import pybullet as pb

from twin.config import TwinConfig
from twin.scenarios import make_scenario
from twin.sim import TwinSim
from twin.vehicle import DriveCommand


def control_frames(sim: TwinSim, n: int) -> float:
    sim.reset(make_scenario("normal", 1))
    t0 = time.perf_counter()
    for i in range(n):
        sim.set_command(DriveCommand(throttle=0.3, steer=0.5 if (i // 40) % 2 else -0.5))
        sim.step()
    return n / (time.perf_counter() - t0)


def physics_steps(sim: TwinSim, n: int) -> float:
    sim.reset(make_scenario("normal", 1))
    cid = sim.physics_client
    t0 = time.perf_counter()
    for _ in range(n):
        pb.stepSimulation(physicsClientId=cid)
    return n / (time.perf_counter() - t0)


def surround(cfg: TwinConfig, n: int, level: str = "normal") -> float:
    with TwinSim(cfg) as sim:
        sim.reset(make_scenario(level, 1, config=cfg))
        sim.render()
        t0 = time.perf_counter()
        for _ in range(n):
            sim.render()
        return n / (time.perf_counter() - t0)


def lockstep_rtf(cameras: bool, sim_seconds: float = 10.0) -> tuple[float, int]:
    """Real-time factor of a lockstep episode on the key space: the twin node and a trivial
    controller (answers each frame's odometry with a constant command) in two sessions of
    this process, through an embedded router on a free loopback port."""
    import socket

    from keyspace import msgs, topics
    from keyspace.node import Node
    from keyspace.session import EmbeddedRouter, SessionConfig
    from twin.node import TwinNode, TwinNodeConfig

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    cfg = TwinConfig().override("judge", timeout_s=sim_seconds)
    zc = SessionConfig(connect=(ep,))
    with EmbeddedRouter(listen=(ep,)), Node("twin", "/twin", config=zc) as tn, \
            Node("trivial", "/twin", config=zc) as cn, TwinSim(cfg) as sim:
        pub = cn.create_publisher(topics.CONTROL_CMD.resolve("/twin"), topics.CONTROL_CMD.typename)
        cn.create_subscription(topics.ODOM.resolve("/twin"), topics.ODOM.typename, lambda m, i: pub.publish(
            msgs.vehicle_control(msgs.stamp_ns(m.header), throttle=0.2, steer=0.3)))
        twin = TwinNode(sim, tn, TwinNodeConfig(lockstep=True, cameras=cameras))
        time.sleep(0.5)
        t0 = time.perf_counter()
        rec = twin.run_episode(make_scenario("normal", 1, config=cfg))
        wall = time.perf_counter() - t0
    return rec.sim_time_s / wall, twin.missed_commands


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1200)
    ap.add_argument("--renders", type=int, default=60)
    args = ap.parse_args()
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"cpus {os.cpu_count()} | python {platform.python_version()}")
    cfg = TwinConfig()
    with TwinSim(cfg) as sim:
        steps = physics_steps(sim, args.frames * cfg.physics.substeps)
        frames = control_frames(sim, args.frames)
    print(f"physics steps/s (normal level, {cfg.physics.physics_hz} Hz): {steps:8.0f}")
    print(f"control frames/s, no rendering ({cfg.physics.substeps} substeps each): {frames:8.0f}"
          f"  = {frames / cfg.physics.control_hz:.1f}x real time")
    cams = len(cfg.cameras.mounts)
    for w, h in ((160, 120), (320, 240)):
        c = cfg.override("cameras", width_px=w, height_px=h)
        print(f"surround frames/s, {cams} cameras {w}x{h} TinyRenderer: {surround(c, args.renders):6.1f}")
    c = cfg.override("cameras", width_px=160, height_px=120)
    print(f"surround frames/s, {cams} cameras 160x120 TinyRenderer, hard level (image noise): "
          f"{surround(c, args.renders, 'hard'):6.1f}")
    if importlib.util.find_spec("eglRenderer") is not None:
        for w, h in ((160, 120), (320, 240)):
            c = cfg.override("cameras", width_px=w, height_px=h, renderer="egl")
            try:
                print(f"surround frames/s, {cams} cameras {w}x{h} EGL: {surround(c, args.renders):6.1f}")
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f"EGL {w}x{h}: unavailable ({exc})")
    # An episode with a trivial controller and the cameras at 10 Hz.
    with TwinSim(cfg) as sim:
        sim.reset(make_scenario("normal", 1))
        n = 400
        t0 = time.perf_counter()
        for i in range(n):
            sim.set_command(DriveCommand(throttle=0.2, steer=0.3))
            sim.step()
            if i % 2 == 0:
                sim.render()
        wall = time.perf_counter() - t0
    print(f"real-time factor, frames + surround at 10 Hz, default cameras: {n / cfg.physics.control_hz / wall:.2f}")
    for cams_on in (False, True):
        rtf, missed = lockstep_rtf(cams_on)
        print(f"real-time factor, lockstep episode on the key space with a trivial controller, "
              f"{'4 cameras every frame' if cams_on else 'no cameras'}: {rtf:.2f} ({missed} frames missed)")


if __name__ == "__main__":
    main()
