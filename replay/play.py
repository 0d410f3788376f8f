"""``icoil play``'s core: republish a recording on its original keys with its timing.

Each message's CDR bytes go out unchanged on the recorded topic through a
:class:`keyspace.node.Publisher` (``publish_cdr``) with the recorded publish time as the
attachment's source time, at ``log_time`` offsets scaled by ``1/rate`` (or back to back
with ``rate=None``). The player's own publishers number their sequences from 1.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from keyspace.node import Node, Publisher

from .format import TopicFilter, qos_from_yaml
from .reader import Recording

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PlayConfig:
    """``rate``: time scale (2 = twice as fast; None = as fast as possible). ``start_s`` /
    ``end_s``: seconds from the recording's first message. ``loop``: replay until stopped."""

    rate: float | None = 1.0
    topics: tuple[str, ...] = ()
    loop: bool = False
    start_s: float | None = None
    end_s: float | None = None


def due_s(log_time_ns: int, first_ns: int, rate: float | None) -> float:
    """Seconds after the playback start at which a message logged at ``log_time_ns`` is due."""
    if not rate:
        return 0.0
    return max(0.0, (log_time_ns - first_ns) / 1e9 / rate)


@dataclass
class PlayResult:
    published: int = 0
    loops: int = 0
    wall_s: float = 0.0
    max_late_s: float = 0.0


class Player:
    """Plays ``recording`` through ``node``'s publishers (one per recorded topic and type)."""

    def __init__(self, node: Node, recording: Recording, config: PlayConfig = PlayConfig()):
        if config.rate is not None and config.rate <= 0:
            raise ValueError(f"rate must be > 0, got {config.rate}")
        self.node, self.rec, self.config = node, recording, config
        self._want = TopicFilter.of(config.topics)
        self._pubs: dict[tuple[str, str], Publisher] = {}
        rng = recording.time_range_ns()
        self.first_ns = rng[0] if rng else 0
        self.start_ns = self.first_ns + int(config.start_s * 1e9) if config.start_s else None
        self.end_ns = self.first_ns + int(config.end_s * 1e9) if config.end_s is not None else None
        for name, info in recording.topics().items():
            if self._want(name):
                self._pubs[(name, info.typename)] = node.create_publisher(
                    name, info.typename, qos_from_yaml(info.qos_yaml))

    def total(self) -> int | None:
        """Messages one pass publishes (None when a time window makes it unknown cheaply)."""
        if self.start_ns is not None or self.end_ns is not None:
            return None
        return sum(i.count for n, i in self.rec.topics().items() if self._want(n))

    def run(self, stop: Callable[[], bool] = lambda: False,
            on_message: Callable[[int], None] | None = None) -> PlayResult:
        """Publish until done (or ``stop()`` turns true); ``on_message(n)`` after each."""
        res = PlayResult()
        t_start = time.monotonic()
        while True:
            t0 = time.monotonic()
            base = None
            for m in self.rec.messages(self.config.topics or None, self.start_ns, self.end_ns):
                if stop():
                    res.wall_s = time.monotonic() - t_start
                    return res
                base = m.log_time_ns if base is None else base
                wait = t0 + due_s(m.log_time_ns, base, self.config.rate) - time.monotonic()
                while wait > 0 and not stop():
                    time.sleep(min(wait, 0.05))
                    wait = t0 + due_s(m.log_time_ns, base, self.config.rate) - time.monotonic()
                res.max_late_s = max(res.max_late_s, -wait)
                pub = self._pubs.get((m.topic, m.typename))
                if pub is None:
                    continue
                pub.publish_cdr(m.data, source_time_ns=m.publish_time_ns)
                res.published += 1
                if on_message is not None:
                    on_message(1)
            res.loops += 1
            if not self.config.loop or stop() or base is None:
                break
        res.wall_s = time.monotonic() - t_start
        return res
