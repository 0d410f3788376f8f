"""CO benchmarks: MPC solve time vs number of obstacles (FATROP vs IPOPT, one core) and
closed-loop parking on the numpy plant (a test double of the twin) over random spawn poses.

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--solves 200] [--seeds 50] [--skip-closed-loop]``
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from icoil.co.controller import COController, ParkingTask  # noqa: E402
from icoil.co.geometry import Box, Footprint, boxes_to_rows, footprint_clearance, wall_clearance  # noqa: E402
from icoil.co.lot import LOT, parked_car, slot_goal  # noqa: E402
from icoil.co.mpc import MPC, MPCConfig  # noqa: E402
from icoil.co.plant import BicyclePlant  # noqa: E402


def corridor_boxes(k: int) -> list[Box]:
    """k boxes alternating above/below a straight lane y = 0.6, spaced 0.3 m in x, each close
    enough (0.19 m above, 0.25 m below the lane centre) that the car weaves between them (the
    corridor is 0.44 m for a 0.41 m wide circle + d_safe band): the constraints are active."""
    out = []
    for j in range(k):
        side = 1 if j % 2 == 0 else -1
        out.append(Box(x=-0.9 + 0.3 * j, y=0.6 + (0.29 if side > 0 else -0.35), yaw=0.0, length_m=0.2, width_m=0.2,
                       id=j))
    return out


def time_solves(solver: str, k: int, n: int) -> tuple[np.ndarray, int, float]:
    """``solver`` "fatrop", "ipopt", or "fatrop>ipopt" (the controller's default: FATROP,
    IPOPT when FATROP fails)."""
    fallback = ">" in solver
    mpc = MPC(MPCConfig(solver=solver.split(">")[0], fallback_solver=fallback, reach_m=10.0))
    cfg = mpc.cfg
    boxes = corridor_boxes(k)
    times, fails, active = [], 0, []
    state = np.array([-1.4, 0.6, 0.0, 0.2, 0.0])
    mpc.problem(k)
    for i in range(n):
        if state[0] > 2.0:
            state = np.array([-1.4, 0.6, 0.0, 0.2, 0.0])
            mpc.reset()
        ref = np.zeros((cfg.horizon, 5))
        ref[:, 0] = state[0] + 0.3 * cfg.dt_s * np.arange(1, cfg.horizon + 1)
        ref[:, 1], ref[:, 2], ref[:, 4] = 0.6, 1.0, 0.3
        res = mpc.solve(state, ref, boxes, LOT, 1)
        times.append(res.solve_time_s)
        if not res.ok:
            fails += 1
            mpc.reset()
            state = state.copy()
            state[0] += 0.015
            continue
        if k:
            rows = boxes_to_rows(boxes)
            c = footprint_clearance(mpc.fp, res.states[:, 0], res.states[:, 1], res.states[:, 2], rows)
            active.append(np.any(c < cfg.d_safe_m + 0.01))
        state = res.states[0] + 0.5 * (res.states[1] - res.states[0])   # 20 Hz control step
    return np.array(times) * 1e3, fails, float(np.mean(active)) if active else 0.0


def closed_loop(seeds: int) -> None:
    fp = Footprint()
    goal = slot_goal(5)
    task = ParkingTask(goal=goal, lot=LOT)
    ok, times, solve = 0, [], []
    collisions = 0
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        third = int(rng.choice([i for i in range(10) if i not in (4, 5, 6)]))
        boxes = [parked_car(4, 1), parked_car(6, 2), parked_car(third, 3)]
        rows = boxes_to_rows(boxes)
        start = (rng.uniform(-2.0, -0.6), rng.uniform(0.65, 1.25), rng.uniform(-0.26, 0.26))
        ctl, plant = COController(), BicyclePlant(*start)
        parked, hit = False, False
        for i in range(int(60 / 0.05)):
            cmd, st = ctl.step(i * 50_000_000, plant.state, boxes, task)
            if st.mpc_ok:
                solve.append(st.solve_time_s)
            if st.phase == "parked":
                parked = True
                break
            plant.step(cmd, 0.05)
            if (footprint_clearance(fp, plant.x, plant.y, plant.yaw, rows) < 0
                    or wall_clearance(fp, plant.x, plant.y, plant.yaw, LOT) < 0):
                hit = True
        dyaw = math.atan2(math.sin(plant.yaw - goal.yaw), math.cos(plant.yaw - goal.yaw))
        success = (parked and not hit and abs(plant.x - goal.x) < 0.05
                   and abs(dyaw) < math.radians(10) and abs(plant.v) < 0.05)
        ok += success
        collisions += hit
        if success:
            times.append(i * 0.05)
        else:
            print(f"  seed {seed}: start {np.round(start, 2)} parked={parked} hit={hit} "
                  f"err x={plant.x - goal.x:+.3f} yaw={math.degrees(dyaw):+.1f} deg")
    s = np.array(solve) * 1e3
    print(f"closed loop (numpy plant, easy, {seeds} seeds): success {ok}/{seeds} "
          f"({100 * ok / seeds:.0f} %), collisions {collisions}, parking time median "
          f"{np.median(times):.1f} s, MPC solve median {np.median(s):.2f} ms p99 {np.percentile(s, 99):.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--solves", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--skip-closed-loop", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"machine: {platform.platform()} | {platform.processor() or platform.machine()} | "
          f"python {platform.python_version()} | one core pinned")
    ks = (0, 3, 5, 10)
    for solver in ("fatrop", "ipopt", "fatrop>ipopt"):
        med = []
        for k in ks:
            n = args.solves if solver != "ipopt" else max(50, args.solves // 2)
            t, fails, act = time_solves(solver, k, n)
            med.append(np.median(t))
            print(f"{solver:12s} H=20 K={k:2d}: median {np.median(t):6.2f} ms  p99 "
                  f"{np.percentile(t, 99):6.2f} ms  ({n} solves, {fails} failed, "
                  f"{100 * act:.0f} % with an active obstacle constraint)")
        x, y = np.log(1 + np.array(ks)), np.log(np.array(med))
        b = np.polyfit(x, y, 1)[0]
        b2 = np.polyfit(np.log(np.array(ks[1:])), y[1:], 1)[0]
        print(f"{solver}: median ~ (1+K)^{b:.2f} over K=0..10; ~ K^{b2:.2f} over K=3..10 "
              f"(the paper's complexity model assumes a 3.5 power)")
    if not args.skip_closed_loop:
        t0 = time.perf_counter()
        closed_loop(args.seeds)
        print(f"closed loop wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
