"""CO as a controller policy on the key space (``icoil drive --mode co``)."""

from __future__ import annotations

import logging
import time

from icoil.co.controller import COConfig, COController
from icoil.controller_node import Decision, Frame

MODE_CO = 1
log = logging.getLogger(__name__)


class COPolicy:
    """Wraps :class:`COController`: boxes + odometry in, command out."""

    needs_bev = False

    def __init__(self, config: COConfig | None = None, prebuild: bool = False):
        """``prebuild``: build every obstacle bucket's solver now (``icoil drive`` does; a
        bucket built mid-drive stalls that frame by 0.1-0.5 s)."""
        self.controller = COController(config or COConfig())
        if prebuild:
            log.info("CO: built the MPC for every obstacle bucket in %.1f s", self.controller.mpc.prebuild())
        self._path_id = None
        self.solve_times: list[float] = []

    def reset(self) -> None:
        self.controller.reset()
        self._path_id = None

    def counters(self) -> dict[str, int]:
        """Counts the node reports on /diagnostics (a solver call abandoned past its bound)."""
        return {"solver_timeouts": self.controller.mpc.solver_timeouts}

    def command_sent(self, stamp_ns: int, command, latency_ns: int) -> None:
        """The controller node sent ``command`` for ``stamp_ns`` ``latency_ns`` after the frame's
        odometry: CO's prediction of the commands in flight uses the measured time."""
        self.controller.record_sent(stamp_ns, command, latency_ns)

    def decide(self, frame: Frame) -> Decision:
        t0 = time.perf_counter()
        cmd, st = self.controller.step(frame.stamp_ns, frame.ego, frame.boxes, frame.task, frame.latency_ns)
        elapsed = time.perf_counter() - t0
        self.solve_times.append(elapsed)
        path = None
        if self.controller.path is not None and id(self.controller.path) != self._path_id:
            self._path_id = id(self.controller.path)
            path = self.controller.path.waypoints()
        detail = f"{st.phase} {st.mpc_status} seg {st.segment + 1}/{st.n_segments} replans {st.replans}"
        return Decision(command=cmd, mode=MODE_CO, detail=detail, co_time_s=elapsed, path=path,
                        extra={"phase": st.phase, "mpc_ok": st.mpc_ok, "solver": st.solver})
