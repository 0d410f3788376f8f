"""The CO model-predictive controller (the paper's MPC, DESIGN.md section 5), built once in CasADi.

State s = (x, y, yaw, v, delta) of base_link in odom (m, rad, m/s, rad); input a = (accel m/s^2,
steer rate rad/s). Kinematic bicycle, RK4 over ``dt_s``::

    x' = v cos(yaw),  y' = v sin(yaw),  yaw' = v tan(delta) / L,  v' = accel,  delta' = rate

    min  sum_{k=1..H} w_p |p_k - p*_k|^2 + w_h |(cos,sin)yaw_k - (cos,sin)yaw*_k|^2 + w_v (v_k - v*_k)^2
         + sum_{k=0..H-1} w_a accel_k^2 + w_r rate_k^2      (terminal state weighted by w_term)
    s.t. s_{k+1} = F(s_k, a_k), s_0 = measured state,
         dist(c_{k,i}, box_j(t_k))^2 >= (r + d_safe)^2   every circle i, obstacle j, step k >= 1,
         every footprint corner inside the lot by wall_margin_m,   bounds on v, delta, accel, rate.

``dist`` is the exact point-to-rectangle distance (squared, a C1 function; inside the box it is
continued as minus the squared penetration depth so the solver is pushed out); box_j(t_k) is the
box moved at its constant velocity for k dt seconds. Obstacle slots are padded with far-away
dummies to the next size in ``obstacle_buckets``; one compiled solver per bucket, built lazily.
The solver is FATROP (stage-wise structure, DESIGN.md section 9) with IPOPT as fallback.

Every solver call is bounded by ``max_solve_s`` of wall time (IPOPT also gets it as its own
``max_wall_time``): FATROP has no time limit, and once, under perception boxes, it spent 20+
minutes in one restoration phase despite ``max_iter``. A call past the bound is abandoned
(:mod:`icoil.co.deadline`), returns status ``solver_timeout`` (the controller brakes), and that
solver's memory is not touched again: the other one takes over, and ``solver_retry_s`` later a
fresh instance of the dropped one is built (at most ``max_abandoned_calls`` abandoned calls in
all). ``solver_timeouts`` counts them. Until session 10 a dropped solver never came back: on a
host loaded past the 1 s bound both went in one episode and the controller answered
``no_solver`` (brake) for every later episode of its process (bench hard 1202-1206, 5 x 60 s).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import casadi as ca
import numpy as np

from icoil.co.deadline import DeadlineRunner
from icoil.co.errors import SolveTimeoutError
from icoil.co.geometry import (DYNAMIC_KINDS, Footprint, LotBounds, box_distance, boxes_to_rows,
                               moving_footprint_clearance, wall_clearance)

__all__ = ["MPCConfig", "MPCResult", "MPC", "NX", "NU"]

log = logging.getLogger(__name__)
NX, NU, NREF, NOBS = 5, 2, 5, 8
_DUMMY = np.array([1e4, 1e4, 1.0, 0.0, 1e-3, 1e-3, 0.0, 0.0])
_NO_WALLS = LotBounds(x_min=-1e6, x_max=1e6, y_min=-1e6, y_max=1e6)  # box clearances alone


@dataclasses.dataclass(frozen=True, kw_only=True)
class MPCConfig:
    """MPC settings. Speeds m/s, angles rad, lengths m, times s."""

    horizon: int = 20
    dt_s: float = 0.1
    max_fwd_speed_mps: float = 0.35
    max_rev_speed_mps: float = 0.25
    max_steer_rad: float = 0.5
    max_accel_mps2: float = 1.0
    max_steer_rate_rps: float = 3.0
    d_safe_m: float = 0.04
    wall_margin_m: float = 0.01
    w_pos: float = 10.0
    w_heading: float = 2.0
    w_speed: float = 1.0
    w_accel: float = 0.1
    w_steer_rate: float = 0.05
    w_terminal: float = 5.0
    obstacle_buckets: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 8, 10)
    reach_m: float = 1.5            # obstacles farther than this from the car are ignored
    solver: str = "fatrop"          # "fatrop" or "ipopt"; the other one is the fallback
    fallback_solver: bool = True
    max_iter: int = 60
    tol: float = 1e-4
    constraint_tol_m: float = 2e-3  # accepted violation when checking a returned plan
    mu_init: float = 1e-4
    jit: bool = False               # compile the NLP functions to C (needs a C compiler)
    max_solve_s: float | None = 1.0  # wall-clock bound on one solver call (None: unbounded)
    # a solver dropped after a timeout is built afresh this long after (wall s), while fewer
    # than max_abandoned_calls calls have been abandoned in all (each may go on burning a core)
    solver_retry_s: float = 5.0
    max_abandoned_calls: int = 8
    # A box reaching at most this far into the car at the start is taken for what it must be, a
    # perception error (the car is not touching it: contact ends the episode, or hits the real
    # car): the pair is held to "no deeper than now", so the car may back away from it. Deeper
    # overlaps, or any with a wall, are refused ("infeasible_start": brake).
    max_start_overlap_m: float = 0.05
    # the fallback solver runs only when the first one failed within this (s): one that spent a
    # control period failing has answered (brake now, not after another 100-200 ms of IPOPT)
    fallback_within_s: float = 0.03
    static_speed_mps: float = 0.05   # boxes faster than this are moving (as the planner's)


@dataclasses.dataclass(frozen=True)
class MPCResult:
    """Outcome of one solve. ``ok`` False means: do not follow, brake (``status`` says why)."""

    ok: bool
    status: str
    states: np.ndarray          # (H+1, 5) predicted states (x, y, yaw, v, delta)
    inputs: np.ndarray          # (H, 2) accel, steer rate
    solve_time_s: float
    solver: str
    n_obstacles: int
    iterations: int = 0


def _rk4(f, s, u, dt):
    k1 = f(s, u)
    k2 = f(s + 0.5 * dt * k1, u)
    k3 = f(s + 0.5 * dt * k2, u)
    k4 = f(s + dt * k3, u)
    return s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


class _Problem:
    """One NLP for K obstacle slots, laid out stage by stage for FATROP."""

    def __init__(self, cfg: MPCConfig, fp: Footprint, k_obs: int, solver: str):
        H, dt = cfg.horizon, cfg.dt_s
        self.k_obs, self.solver_name = k_obs, solver
        s, u = ca.SX.sym("s", NX), ca.SX.sym("u", NU)
        rhs = ca.vertcat(s[3] * ca.cos(s[2]), s[3] * ca.sin(s[2]),
                         s[3] * ca.tan(s[4]) / fp.WHEELBASE_M, u[0], u[1])
        fc = ca.Function("f", [s, u], [rhs])
        F = ca.Function("F", [s, u], [_rk4(fc, s, u, dt)])
        s0 = ca.SX.sym("s0", NX)
        ref = ca.SX.sym("ref", NREF, H)
        obs = ca.SX.sym("obs", NOBS, k_obs)
        p = ca.vertcat(s0, ca.vec(ref), ca.vec(obs))
        X = [ca.SX.sym(f"x{k}", NX) for k in range(H + 1)]
        U = [ca.SX.sym(f"u{k}", NU) for k in range(H)]
        rad2 = (fp.circle_radius_m + cfg.d_safe_m) ** 2
        offs, corners = fp.circle_offsets_m, fp.corners_m

        def path_g(xk, k):
            g, kinds = [], []
            c, sn = ca.cos(xk[2]), ca.sin(xk[2])
            for j in range(k_obs):
                o = obs[:, j]
                bx, by = o[0] + o[6] * k * dt, o[1] + o[7] * k * dt
                for off in offs:
                    dx, dy = xk[0] + c * off - bx, xk[1] + sn * off - by
                    uu = o[2] * dx + o[3] * dy
                    vv = -o[3] * dx + o[2] * dy
                    du = ca.fmax(ca.fabs(uu) - o[4], 0.0)
                    dv = ca.fmax(ca.fabs(vv) - o[5], 0.0)
                    pen = ca.fmax(-ca.fmax(ca.fabs(uu) - o[4], ca.fabs(vv) - o[5]), 0.0)
                    g.append(du * du + dv * dv - pen * pen)
                    kinds.append("obs")
            for ax, ay in corners:
                g.append(xk[0] + c * ax - sn * ay)
                kinds.append("wx")
                g.append(xk[1] + sn * ax + c * ay)
                kinds.append("wy")
            return g, kinds

        def stage_cost(xk, r, w):
            e = (cfg.w_pos * ((xk[0] - r[0]) ** 2 + (xk[1] - r[1]) ** 2)
                 + cfg.w_heading * ((ca.cos(xk[2]) - r[2]) ** 2 + (ca.sin(xk[2]) - r[3]) ** 2)
                 + cfg.w_speed * (xk[3] - r[4]) ** 2)
            return w * e

        w, g, self.kinds = [], [], []
        J = 0
        for k in range(H):
            w += [X[k], U[k]]
            g.append(X[k + 1] - F(X[k], U[k]))
            self.kinds += ["eq"] * NX
            if k == 0:
                g.append(X[0] - s0)
                self.kinds += ["eq"] * NX
            else:
                gk, kk = path_g(X[k], k)
                g += gk
                self.kinds += kk
                J += stage_cost(X[k], ref[:, k - 1], 1.0)
            J += cfg.w_accel * U[k][0] ** 2 + cfg.w_steer_rate * U[k][1] ** 2
        w.append(X[H])
        gk, kk = path_g(X[H], H)
        g += gk
        self.kinds += kk
        J += stage_cost(X[H], ref[:, H - 1], cfg.w_terminal)
        self.kinds = np.array(self.kinds)
        self.rad2 = rad2
        nlp = {"x": ca.vertcat(*w), "p": p, "f": J, "g": ca.vertcat(*g)}
        eq = [bool(k == "eq") for k in self.kinds]
        if solver == "fatrop":
            opts = {"structure_detection": "auto", "equality": eq, "print_time": False,
                    "fatrop": {"print_level": 0, "max_iter": cfg.max_iter, "tol": cfg.tol,
                               "mu_init": cfg.mu_init}}
        else:
            opts = {"print_time": False,
                    "ipopt": {"print_level": 0, "max_iter": cfg.max_iter, "tol": cfg.tol,
                              "sb": "yes", "warm_start_init_point": "yes", "mu_init": cfg.mu_init}}
            if cfg.max_solve_s is not None:
                opts["ipopt"]["max_wall_time"] = float(cfg.max_solve_s)
        if cfg.jit:
            opts.update({"jit": True, "compiler": "shell",
                         "jit_options": {"flags": ["-O1"], "verbose": False}})
        self.solver = ca.nlpsol(f"mpc_{solver}_{k_obs}", solver, nlp, opts)
        self.n_w = int(nlp["x"].shape[0])


class MPC:
    """The CO MPC. ``solve(state, ref, boxes, lot, v_bounds)`` -> :class:`MPCResult`."""

    def __init__(self, cfg: MPCConfig = MPCConfig(), fp: Footprint = Footprint()):
        self.cfg, self.fp = cfg, fp
        self._problems: dict[tuple[str, int], _Problem] = {}
        self._warm: np.ndarray | None = None   # (H+1, NX+NU) last accepted solution
        self._runner = DeadlineRunner("mpc-solve")
        self._benched_at: dict[str, float] = {}   # solvers dropped after a timeout -> time.monotonic() then
        self.solver_timeouts = 0

    def reset(self) -> None:
        """Forget the warm start (after a fallback, a replan or a segment switch)."""
        self._warm = None

    def problem(self, k_obs: int, solver: str | None = None) -> _Problem:
        """The compiled problem for the smallest bucket holding ``k_obs`` obstacles."""
        solver = solver or self.cfg.solver
        bucket = next((b for b in sorted(self.cfg.obstacle_buckets) if b >= k_obs),
                      max(self.cfg.obstacle_buckets))
        key = (solver, bucket)
        if key not in self._problems:
            t0 = time.perf_counter()
            self._problems[key] = _Problem(self.cfg, self.fp, bucket, solver)
            log.info("built %s MPC for %d obstacles in %.2f s", solver, bucket,
                     time.perf_counter() - t0)
        return self._problems[key]

    @property
    def benched(self) -> set[str]:
        """The solvers dropped after a timeout and not yet brought back."""
        return set(self._benched_at)

    def _retry_benched(self) -> None:
        """Bring back a solver dropped ``solver_retry_s`` ago (a fresh instance is built when
        next used), unless too many calls have been abandoned already."""
        if not self._benched_at or self._runner.abandoned >= self.cfg.max_abandoned_calls:
            return
        now = time.monotonic()
        for name, at in list(self._benched_at.items()):
            if now - at >= self.cfg.solver_retry_s:
                del self._benched_at[name]
                log.warning("MPC %s dropped %.0f s ago: building it afresh (%d calls abandoned so far)",
                            name, now - at, self._runner.abandoned)

    def _solver_order(self, solver: str | None) -> list[str]:
        """``solver`` alone when named; else the configured one, then its fallback."""
        if solver is not None:
            return [solver]
        first = self.cfg.solver
        return [first] + (["ipopt" if first == "fatrop" else "fatrop"] if self.cfg.fallback_solver else [])

    def prebuild(self) -> float:
        """Build every bucket's problem for the solver and its fallback now; returns seconds.

        Built lazily, a bucket the car first needs mid-drive (a pedestrian comes into reach, a
        noise blob adds a box) stalls that frame by its build time: 0.1-0.5 s per bucket here,
        longer under load, while the lockstep twin (and the real car) go on at the old command."""
        t0 = time.perf_counter()
        for name in self._solver_order(None):
            for b in self.cfg.obstacle_buckets:
                self.problem(b, name)
        return time.perf_counter() - t0

    def select_obstacles(self, state: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Rows of the boxes within ``reach_m`` of the car over the horizon, nearest first."""
        return rows[self._select(state, rows)]

    def _select(self, state: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Indices of :meth:`select_obstacles`' rows."""
        if len(rows) == 0:
            return np.zeros(0, int)
        T = self.cfg.horizon * self.cfg.dt_s
        d_now = box_distance(state[0], state[1], rows)
        moved = rows.copy()
        moved[:, 0:2] += rows[:, 6:8] * T
        d = np.minimum(d_now, box_distance(state[0], state[1], moved))
        keep = np.argsort(d)[: max(self.cfg.obstacle_buckets)]
        keep = keep[d[keep] <= self.cfg.reach_m + self.fp.LENGTH_M]
        if len(rows) > len(keep):
            log.debug("MPC ignores %d far obstacles", len(rows) - len(keep))
        return keep

    def _guess(self, state: np.ndarray, ref: np.ndarray, H: int) -> np.ndarray:
        if self._warm is not None:
            z = np.vstack([self._warm[1:], self._warm[-1:]])
            z[-1, NX:] = 0.0
        else:
            # cold start: stand still at the current pose (feasible whenever the start is clear)
            z = np.zeros((H + 1, NX + NU))
            z[:, 0:NX] = state
            z[1:, 3] = 0.0
        z[0, 0:NX] = state
        return z

    def solve(self, state, ref: np.ndarray, boxes, lot: LotBounds, direction: int = 1,
              solver: str | None = None) -> MPCResult:
        """One MPC solve.

        ``state`` (x, y, yaw, v, delta); ``ref`` (H, 5) rows (x*, y*, cos yaw*, sin yaw*, v*)
        for steps 1..H; ``boxes`` Box list or (K, 8) rows; ``direction`` +1 forward, -1 reverse
        limits the speed sign on steps 1..H (so the car never creeps the wrong way).
        """
        cfg, H = self.cfg, self.cfg.horizon
        t0 = time.perf_counter()
        state = np.asarray(state, float)
        if isinstance(boxes, np.ndarray):
            rows = boxes
            dynamic = np.hypot(rows[:, 6], rows[:, 7]) > cfg.static_speed_mps if len(rows) else np.zeros(0, bool)
        else:
            boxes = list(boxes)
            rows = boxes_to_rows(boxes)
            dynamic = np.array([b.kind in DYNAMIC_KINDS or b.speed_mps > cfg.static_speed_mps for b in boxes], bool)
        keep = self._select(state, rows)
        rows, dynamic = rows[keep], dynamic[keep]
        empty = (np.zeros((H + 1, NX)), np.zeros((H, NU)))
        if not np.all(np.isfinite(state)) or not np.all(np.isfinite(ref)):
            return MPCResult(False, "invalid_input", *empty, time.perf_counter() - t0, "none", len(rows))
        box0 = self._clearance(state[None, :], rows, _NO_WALLS, 0, d_safe_m=0.0) if len(rows) else np.inf
        wall0 = self._clearance(state[None, :], rows[:0], lot, 0, d_safe_m=0.0)
        if wall0 < -cfg.constraint_tol_m or box0 < -max(cfg.constraint_tol_m, cfg.max_start_overlap_m):
            self.reset()
            return MPCResult(False, "infeasible_start", *empty, time.perf_counter() - t0, "none",
                             len(rows))
        if np.any(dynamic) and self._clearance(state[None, :], rows[dynamic], _NO_WALLS, 0) < -cfg.constraint_tol_m \
                and not self._moves_away(state, rows[dynamic], direction):
            # a pedestrian already inside d_safe, and the segment's direction does not lead away
            # from it: holding it to "no closer than now" on covering circles does not keep the
            # rectangle's corner off it (bench normal 1004: the car crept on into a pedestrian
            # that had stopped 2 cm off it, its velocity still estimated as leaving). Brake now,
            # without spending a solve. Leading away (a re-plan around it where it stands backs
            # out), the relaxed solve goes ahead: a pedestrian pacing in the blind zone in front
            # of the car would otherwise hold it for ever (bench seed 1014).
            self.reset()
            return MPCResult(False, "pedestrian_within_d_safe", *empty, time.perf_counter() - t0, "none",
                             len(rows))
        self._retry_benched()
        order = [n for n in self._solver_order(solver) if n not in self._benched_at]
        if not order:
            return MPCResult(False, "no_solver", *empty, time.perf_counter() - t0, "none", len(rows))
        # pairs relaxed by _relax_close_pairs are held to "no closer than at the start" (no
        # deeper, for a box that overlaps the car at the start); a start nearer a wall than the
        # margin keeps its own clearance from it
        d_eff = min(cfg.d_safe_m, box0)
        wall_m = min(cfg.wall_margin_m, max(wall0 - 1e-3, 0.0))
        res = None
        for name in order:
            if res is not None and time.perf_counter() - t0 > cfg.fallback_within_s:
                log.debug("MPC: no fallback after %.0f ms of %s", 1e3 * (time.perf_counter() - t0), res.solver)
                break
            res = self._solve_with(name, state, ref, rows, lot, direction, t0, d_eff, wall_m)
            if res.ok:
                self._warm = np.column_stack([res.states, np.vstack([res.inputs, [0.0, 0.0]])])
                return res
            self.reset()
            log.debug("MPC %s failed: %s", name, res.status)
        return res

    def _bounds(self, prob: _Problem, state, lot: LotBounds, direction: int, m: float):
        cfg, H = self.cfg, self.cfg.horizon
        lbx = np.full((H + 1, NX + NU), -np.inf)
        ubx = np.full((H + 1, NX + NU), np.inf)
        vmax = cfg.max_fwd_speed_mps if direction >= 0 else 0.0
        vmin = 0.0 if direction >= 0 else -cfg.max_rev_speed_mps
        ramp = 0.9 * cfg.max_accel_mps2 * cfg.dt_s * np.arange(1, H + 1)
        lbx[1:, 3] = np.minimum(vmin, state[3] + ramp)
        ubx[1:, 3] = np.maximum(vmax, state[3] - ramp)
        lbx[1:, 4], ubx[1:, 4] = -cfg.max_steer_rad, cfg.max_steer_rad
        lbx[:, 5], ubx[:, 5] = -cfg.max_accel_mps2, cfg.max_accel_mps2
        lbx[:, 6], ubx[:, 6] = -cfg.max_steer_rate_rps, cfg.max_steer_rate_rps
        lbx, ubx = lbx.ravel()[: prob.n_w], ubx.ravel()[: prob.n_w]
        kinds = prob.kinds
        lbg = np.where(kinds == "eq", 0.0, np.where(kinds == "obs", prob.rad2,
                       np.where(kinds == "wx", lot.x_min + m, lot.y_min + m)))
        ubg = np.where(kinds == "eq", 0.0, np.where(kinds == "obs", np.inf,
                       np.where(kinds == "wx", lot.x_max - m, lot.y_max - m)))
        return lbx, ubx, lbg, ubg

    def _relax_close_pairs(self, prob: _Problem, state, obs: np.ndarray, lbg: np.ndarray) -> None:
        """An obstacle already closer than d_safe (a pedestrian that stopped beside the car)
        would make the problem infeasible from the first step and the car would brake for
        ever. For such (obstacle, circle) pairs the bound becomes "no closer than now":
        the car may hold or move away, never approach. Pairs outside d_safe keep it."""
        offs = self.fp.circle_offsets_m
        c, sn = np.cos(state[2]), np.sin(state[2])
        cx, cy = state[0] + c * offs, state[1] + sn * offs  # (n_c,)
        o = obs[:, None, :]
        dx, dy = cx[None, :] - o[..., 0], cy[None, :] - o[..., 1]
        uu = o[..., 2] * dx + o[..., 3] * dy
        vv = -o[..., 3] * dx + o[..., 2] * dy
        du = np.maximum(np.abs(uu) - o[..., 4], 0.0)
        dv = np.maximum(np.abs(vv) - o[..., 5], 0.0)
        pen = np.maximum(-np.maximum(np.abs(uu) - o[..., 4], np.abs(vv) - o[..., 5]), 0.0)
        g0 = (du * du + dv * dv - pen * pen).ravel()  # (k_obs * n_c,), the order of path_g
        lb = np.minimum(prob.rad2, g0 - 1e-6)
        mask = prob.kinds == "obs"
        n = int(mask.sum())
        if n and n % len(lb) == 0 and np.any(lb < prob.rad2):
            lbg[mask] = np.tile(lb, n // len(lb))

    def _solve_with(self, name, state, ref, rows, lot, direction, t0, d_eff, wall_m) -> MPCResult:
        cfg, H = self.cfg, self.cfg.horizon
        prob = self.problem(len(rows), name)
        obs = np.tile(_DUMMY, (prob.k_obs, 1))
        obs[: len(rows)] = rows
        p = np.concatenate([state, ref.T.ravel(order="F"), obs.T.ravel(order="F")])
        z0 = self._guess(state, ref, H).ravel()[: prob.n_w]
        lbx, ubx, lbg, ubg = self._bounds(prob, state, lot, direction, wall_m)
        self._relax_close_pairs(prob, state, obs, lbg)
        z0 = np.clip(z0, lbx, ubx)
        def call():
            return prob.solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg), prob.solver.stats()

        try:
            sol, stats = self._runner.run(call, cfg.max_solve_s)
        except SolveTimeoutError as exc:
            # the abandoned call still owns this solver's memory: never touch it again
            self.solver_timeouts += 1
            self._benched_at[name] = time.monotonic()
            for key in [k for k in self._problems if k[0] == name]:
                del self._problems[key]
            log.error("MPC %s solve timed out (%d obstacles, state %s): %s; %s is dropped (a fresh one "
                      "in %.0f s)", name, len(rows), np.round(state, 3).tolist(), exc, name, self.cfg.solver_retry_s)
            return MPCResult(False, "solver_timeout", np.zeros((H + 1, NX)), np.zeros((H, NU)),
                             time.perf_counter() - t0, name, len(rows))
        except RuntimeError as exc:   # CasADi raises on NaN in user functions
            return MPCResult(False, f"solver_error: {exc}", np.zeros((H + 1, NX)),
                             np.zeros((H, NU)), time.perf_counter() - t0, name, len(rows))
        z = np.concatenate([np.asarray(sol["x"]).ravel(), np.zeros(NU)]).reshape(H + 1, NX + NU)
        states, inputs = z[:, :NX], z[:H, NX:]
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success", False)) and np.all(np.isfinite(z))
        if ok and self._clearance(states[1:], rows, lot, 1, d_safe_m=d_eff,
                                  wall_margin_m=wall_m) < -cfg.constraint_tol_m:
            ok, status = False, "constraint_violation"
        return MPCResult(ok, status if not ok else "ok", states, inputs,
                         time.perf_counter() - t0, name, len(rows),
                         int(stats.get("iter_count", 0)))

    def _moves_away(self, state, rows: np.ndarray, direction: int) -> bool:
        """Whether a 2 cm straight step in ``direction`` gains clearance from ``rows``."""
        step = np.array(state, float)
        step[0] += 0.02 * direction * np.cos(state[2])
        step[1] += 0.02 * direction * np.sin(state[2])
        return (self._clearance(step[None, :], rows, _NO_WALLS, 0, d_safe_m=0.0)
                > self._clearance(np.asarray(state, float)[None, :], rows, _NO_WALLS, 0, d_safe_m=0.0) + 1e-4)

    def _clearance(self, states: np.ndarray, rows: np.ndarray, lot: LotBounds, k0: int,
                   d_safe_m: float | None = None, wall_margin_m: float | None = None) -> float:
        """Worst margin (m) of ``states`` (steps k0, k0+1, ...) against d_safe and the walls.

        With ``d_safe_m=0`` it measures plain overlap (the start-state check).
        """
        cfg = self.cfg
        d_safe = cfg.d_safe_m if d_safe_m is None else d_safe_m
        if wall_margin_m is None:
            wall_margin_m = cfg.wall_margin_m if d_safe_m is None else 0.0
        wall_m = wall_margin_m
        worst = float(np.min(wall_clearance(self.fp, states[:, 0], states[:, 1], states[:, 2], lot))
                      - wall_m)
        if len(rows):
            t = (k0 + np.arange(len(states))) * cfg.dt_s
            c = moving_footprint_clearance(self.fp, states[:, 0], states[:, 1], states[:, 2], t, rows)
            worst = min(worst, float(c.min()) - d_safe)
        return worst
