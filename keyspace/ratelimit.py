"""Rate-limited logging for control loops: one bad message a frame must not flood the log."""

from __future__ import annotations

import logging
import threading
import time


class RateLimitedLog:
    """Logs at most one record per ``period_s``; counts what it held back and says so."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0):
        self.logger = logger
        self.period_s = period_s
        self._last = -float("inf")
        self._suppressed = 0
        self._lock = threading.Lock()

    def log(self, level: int, msg: str, *args) -> bool:
        now = time.monotonic()
        with self._lock:
            if now - self._last < self.period_s:
                self._suppressed += 1
                return False
            self._last = now
            held, self._suppressed = self._suppressed, 0
        if held:
            msg = msg + " (%d similar messages suppressed)"
            args = (*args, held)
        self.logger.log(level, msg, *args)
        return True

    def warning(self, msg: str, *args) -> bool:
        return self.log(logging.WARNING, msg, *args)

    def error(self, msg: str, *args) -> bool:
        return self.log(logging.ERROR, msg, *args)
