"""Runners: drive a pure core (bridge or ECU) with a real python-can bus and a clock.

One thread per runner runs a plain recv loop: receive until the core's next deadline, feed
every queued frame in, ``tick`` at the deadline, send what it returns. Calls from other
threads go through ``call`` under a lock. The lifetime is bounded (``stop()``, the context manager, or
``max_lifetime_s``); on exit the port sends the core's safe frames, then shuts the bus.
A bug in the core is logged and counted, never kills the loop silently; after
``max_loop_errors`` the loop ends, which leaves the car safe.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Iterable

from .bridge import TX_MESSAGES, BridgeConfig, BridgeCore, VehicleState
from .bus import BusConfig, CanPort

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.05
# frames read before a tick: a loop that wakes late reads what queued up meanwhile before it
# checks timeouts (before, one frame per tick: after a stall the ECU judged the command stale
# from the oldest queued DRIVE_CMD while newer ones waited behind it, docs/hil.md)
MAX_DRAIN = 64
# a receive timestamp older than this is taken for another clock's (hardware timestamps)
MAX_FRAME_AGE_NS = 10_000_000_000


class CoreRunner:
    """Generic loop around a core with ``on_can_frame``, ``tick``, ``next_deadline_ns``."""

    def __init__(self, core: Any, bus_config: BusConfig, *, tx_ids: Iterable[int],
                 safe_frames: Callable[[], list] | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 max_lifetime_s: float | None = None, max_loop_errors: int = 10,
                 name: str = "can-runner") -> None:
        self.core = core
        self.bus_config = bus_config
        self._tx_ids = tuple(tx_ids)
        self._safe_frames = safe_frames
        self._clock = clock
        self._lifetime_ns = None if max_lifetime_s is None else int(max_lifetime_s * 1e9)
        self._max_loop_errors = max_loop_errors
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._name = name
        self.port: CanPort | None = None
        self.loop_errors = 0
        self._last_frame_ns: int | None = None

    def __enter__(self) -> "CoreRunner":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> "CoreRunner":
        """Open the bus (errors raise here, in the caller) and start the loop thread."""
        self.port = CanPort(self.bus_config, tx_ids=self._tx_ids, safe_frames=self._safe_frames_locked)
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the loop; the port's exit sends the safe frames and closes the bus."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self.port is not None:
            self.port.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``fn(now_ns, *args)`` on the core under the loop's lock."""
        with self._lock:
            return fn(self._clock(), *args, **kwargs)

    def poke(self) -> int:
        """Tick now, from the caller's thread, if the core has something due (a fresh command,
        a new plant state); returns the frames sent. The core's own rules decide what is due,
        so this is the same tick as the loop's, only without waiting for its wake-up."""
        port = self.port
        if port is None or not self.running:
            return 0
        with self._lock:
            now = self._clock()
            if now < self.core.next_deadline_ns():
                return 0
            frames = self.core.tick(now)
            for frame in frames:
                self._after_send(now, port.send(frame))
            return len(frames)

    def _safe_frames_locked(self) -> list:
        if self._safe_frames is None:
            return []
        with self._lock:
            return self._safe_frames()

    def _after_send(self, now_ns: int, ok: bool) -> None:
        """Hook for subclasses (the bridge counts TX failures)."""

    def _frame_time_ns(self, msg: Any) -> int:
        """When the frame was on the bus, on the runner's clock: now minus the age given by
        its receive timestamp (SocketCAN: the kernel's; virtual: the sender's), so a loop that
        wakes late still stamps odometry and RX checks with the bus time. An implausible
        timestamp (negative or over MAX_FRAME_AGE_NS old) falls back to now. Frame times never
        go back: a frame is never earlier than the one before it. (With a 1 s limit, a bridge
        stalled over a second stamped the oldest queued frames "now" and the next ones back in
        time, and its odometry counted the gap twice.)"""
        now = self._clock()
        age_ns = time.time_ns() - int(msg.timestamp * 1e9)
        t = now - age_ns if 0 <= age_ns <= MAX_FRAME_AGE_NS else now
        if self._last_frame_ns is not None:
            t = max(t, self._last_frame_ns)
        self._last_frame_ns = t
        return t

    def _run(self) -> None:
        port = self.port
        assert port is not None
        started = self._clock()
        try:
            with port:
                while not self._stop.is_set():
                    now = self._clock()
                    if self._lifetime_ns is not None and now - started > self._lifetime_ns:
                        break
                    with self._lock:
                        deadline = self.core.next_deadline_ns()
                    msg = port.recv(min(max(0.0, (deadline - now) / 1e9), MAX_WAIT_S))
                    try:
                        with self._lock:
                            drained = 0
                            while msg is not None:
                                self.core.on_can_frame(self._frame_time_ns(msg), msg.arbitration_id,
                                                       bytes(msg.data))
                                drained += 1
                                msg = port.recv(0.0) if drained < MAX_DRAIN else None
                            now = self._clock()
                            if now >= self.core.next_deadline_ns():
                                for frame in self.core.tick(now):
                                    self._after_send(now, port.send(frame))
                    except Exception:  # a core bug: count it, keep the car safe by ending
                        self.loop_errors += 1
                        log.exception("%s: error in loop (%d)", self._name, self.loop_errors)
                        if self.loop_errors >= self._max_loop_errors:
                            break
        finally:
            log.debug("%s: loop ended", self._name)


class BridgeRunner(CoreRunner):
    """BridgeCore over a python-can bus; thread-safe command/enable entry points."""

    def __init__(self, bus_config: BusConfig, config: BridgeConfig | None = None, *,
                 core: BridgeCore | None = None, **kwargs: Any) -> None:
        core = core or BridgeCore(config)
        super().__init__(core, bus_config, tx_ids=[core.codec.frame_id(n) for n in TX_MESSAGES],
                         safe_frames=core.stop_frames, name="bridge", **kwargs)

    def submit_command(self, throttle: float, steer: float, brake: float,
                       reverse: bool = False, hand_brake: bool = False) -> bool:
        ok = self.call(self.core.on_command, throttle, steer, brake, reverse, hand_brake)
        if ok and self.core.config.drive_on_command:
            self.poke()
        return ok

    def enable(self, enable: bool = True) -> bool:
        return self.call(self.core.on_enable, enable)

    def estop(self) -> None:
        self.call(self.core.on_estop)

    def reset_estop(self) -> bool:
        return self.call(self.core.reset_estop)

    def liveliness(self, alive: bool) -> None:
        self.call(self.core.on_liveliness, alive)

    def vehicle_state(self) -> VehicleState:
        with self._lock:
            return self.core.vehicle_state()

    def diagnostics(self) -> dict[str, Any]:
        with self._lock:
            diag = dict(self.core.diagnostics())
            if self.port is not None:
                diag.update({f"bus_{k}": v for k, v in vars(self.port.counters).items()})
            diag["loop_errors"] = self.loop_errors
            return diag

    def _after_send(self, now_ns: int, ok: bool) -> None:
        self.core.on_tx_result(now_ns, ok)
