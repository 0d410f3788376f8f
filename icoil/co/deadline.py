"""Run a blocking call with a wall-clock bound.

CasADi releases the GIL while a solver runs, so the call can run on a worker thread while the
caller waits with a timeout. A call past its deadline cannot be interrupted (it is C++ code);
it is abandoned: the worker is left to finish (or not) on its own, daemonised so it never holds
the process at exit, and the next call starts a fresh worker. Whoever owns the state the call
touched (a solver's memory) must stop using it: :class:`icoil.co.mpc.MPC` drops that solver.

This bounds the controller's loop, not the CPU the abandoned call may go on burning; the
abandoned count is reported so such an event is seen, not hidden.
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Callable, TypeVar

from icoil.co.errors import SolveTimeoutError

__all__ = ["DeadlineRunner"]

log = logging.getLogger(__name__)
T = TypeVar("T")


class DeadlineRunner:
    """``run(fn, timeout_s)`` -> ``fn()``'s result, its exception, or :class:`SolveTimeoutError`."""

    def __init__(self, name: str = "deadline"):
        self.name = name
        self.abandoned = 0
        self._q: queue.SimpleQueue | None = None

    def _start(self) -> queue.SimpleQueue:
        q: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._loop, args=(q,), daemon=True,
                         name=f"{self.name}-{self.abandoned}").start()
        self._q = q
        return q

    @staticmethod
    def _loop(q: queue.SimpleQueue) -> None:
        while True:
            item = q.get()
            if item is None:
                return
            fn, done, out = item
            try:
                out.append((True, fn()))
            except BaseException as exc:  # handed back to the caller, raised there
                out.append((False, exc))
            done.set()

    def run(self, fn: Callable[[], T], timeout_s: float | None) -> T:
        if timeout_s is None:
            return fn()
        q = self._q or self._start()
        done, out = threading.Event(), []
        q.put((fn, done, out))
        if not done.wait(timeout_s):
            self.abandoned += 1
            q.put(None)          # the stuck worker exits if its call ever returns
            self._q = None
            raise SolveTimeoutError(f"{self.name}: call still running after {timeout_s:.3g} s "
                                    f"(abandoned; {self.abandoned} so far)")
        ok, value = out[0]
        if ok:
            return value
        raise value
