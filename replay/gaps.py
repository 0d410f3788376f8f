"""Sequence-gap (drop) accounting per topic and publisher GID. Pure: data in, counts out."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field


@dataclass
class TopicDrops:
    """Counters of one topic: ``gaps`` = messages missing between consecutive sequences of
    one publisher; ``reordered`` = sequences at or below the last one seen (a restarted or
    reordering publisher); ``overflow`` = received but dropped by a full queue."""

    gaps: int = 0
    reordered: int = 0
    overflow: int = 0
    publishers: set[bytes] = field(default_factory=set)

    @property
    def total(self) -> int:
        return self.gaps + self.overflow


class SequenceTracker:
    """Feed it (topic, gid, sequence) in arrival order; it counts the holes.

    The first sequence seen from a publisher starts its count (messages published before the
    recorder joined are not drops).
    """

    def __init__(self) -> None:
        self._last: dict[tuple[str, bytes], int] = {}
        self.topics: dict[str, TopicDrops] = defaultdict(TopicDrops)

    def observe(self, topic: str, gid: bytes | None, sequence: int | None) -> int:
        """Record one arrival; returns the number of messages found missing before it."""
        drops = self.topics[topic]
        if gid is None or sequence is None:
            return 0
        drops.publishers.add(gid)
        key = (topic, gid)
        last = self._last.get(key)
        self._last[key] = sequence if last is None else max(last, sequence)
        if last is None:
            return 0
        if sequence <= last:
            drops.reordered += 1
            return 0
        missing = sequence - last - 1
        drops.gaps += missing
        return missing

    def overflow(self, topic: str, n: int = 1) -> None:
        self.topics[topic].overflow += n

    def total(self) -> int:
        return sum(d.total for d in self.topics.values())
