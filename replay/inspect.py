"""``icoil inspect``'s core: what a recording holds, its gaps, and recovery of a cut file.

Pure functions over a :class:`~replay.reader.Recording`; the CLI prints :func:`report`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

from .format import qos_from_yaml
from .reader import Recording
from .writer import RecordingWriter, WriterConfig

log = logging.getLogger(__name__)


@dataclass
class TopicSummary:
    """One topic: message count, rate (Hz over its own span), sequence gaps per publisher
    (recorded sequences that skip), time gaps (log-time steps over the threshold)."""

    topic: str
    typename: str
    count: int = 0
    bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    sequence_gaps: int = 0
    time_gaps: list[tuple[int, float]] = field(default_factory=list)  # (at log ns, gap s)
    max_gap_s: float = 0.0

    @property
    def rate_hz(self) -> float:
        if self.count < 2 or self.first_ns is None or self.last_ns == self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) / 1e9)


@dataclass
class Summary:
    path: str
    complete: bool
    topics: dict[str, TopicSummary]
    start_ns: int | None
    end_ns: int | None
    messages: int
    chunks: int
    bytes_readable: int
    file_bytes: int
    error: str | None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9


def summarize(rec: Recording, *, gap_threshold_s: float = 0.5) -> Summary:
    """Scan every message once (sequence gaps need them all); ``gap_threshold_s``: report
    log-time gaps longer than this per topic."""
    topics: dict[str, TopicSummary] = {}
    last_seq: dict[str, int] = {}
    for m in rec.messages():
        t = topics.get(m.topic)
        if t is None:
            t = topics[m.topic] = TopicSummary(m.topic, m.typename)
        t.count += 1
        t.bytes += len(m.data)
        if t.last_ns is not None:
            gap = (m.log_time_ns - t.last_ns) / 1e9
            t.max_gap_s = max(t.max_gap_s, gap)
            if gap > gap_threshold_s:
                t.time_gaps.append((m.log_time_ns, gap))
        # the file has no publisher GID: a sequence gap is a jump forward on the topic
        prev = last_seq.get(m.topic)
        if prev is not None and m.sequence > prev + 1:
            t.sequence_gaps += m.sequence - prev - 1
        if m.sequence:
            last_seq[m.topic] = m.sequence
        t.first_ns = m.log_time_ns if t.first_ns is None else min(t.first_ns, m.log_time_ns)
        t.last_ns = m.log_time_ns if t.last_ns is None else max(t.last_ns, m.log_time_ns)
    for name, info in rec.topics().items():  # topics registered but empty
        topics.setdefault(name, TopicSummary(name, info.typename))
    r = rec.recovery()
    firsts = [t.first_ns for t in topics.values() if t.first_ns is not None]
    lasts = [t.last_ns for t in topics.values() if t.last_ns is not None]
    return Summary(str(rec.path), rec.complete, dict(sorted(topics.items())), min(firsts, default=None),
                   max(lasts, default=None), sum(t.count for t in topics.values()), r.chunks,
                   r.bytes_readable, r.file_bytes, r.error)


def report(s: Summary) -> str:
    """The text ``icoil inspect`` prints."""
    lines = [f"file:      {s.path}",
             f"state:     {'complete (summary and index present)' if s.complete else 'UNFINISHED (no summary/footer): read up to the last complete chunk'}"]
    if not s.complete:
        pct = 100.0 * s.bytes_readable / s.file_bytes if s.file_bytes else 0.0
        lines.append(f"recovered: {s.messages} messages in {s.chunks} chunks, {s.bytes_readable} of "
                     f"{s.file_bytes} bytes ({pct:.1f} %); stopped at: {s.error or 'end of file'}")
    if s.start_ns is not None:
        lines.append(f"time:      {s.start_ns} .. {s.end_ns} ns (log time), {s.duration_s:.3f} s")
    lines.append(f"messages:  {s.messages} on {len(s.topics)} topics")
    w = max((len(t) for t in s.topics), default=5)
    lines.append(f"  {'topic':<{w}}  {'count':>7} {'rate Hz':>8} {'MB':>8} {'seq gaps':>8} "
                 f"{'max gap s':>9}  type")
    for t in s.topics.values():
        lines.append(f"  {t.topic:<{w}}  {t.count:>7} {t.rate_hz:>8.2f} {t.bytes / 1e6:>8.3f} "
                     f"{t.sequence_gaps:>8} {t.max_gap_s:>9.3f}  {t.typename}")
    for t in s.topics.values():
        for at, gap in t.time_gaps[:5]:
            lines.append(f"  time gap: {t.topic} {gap:.3f} s before {(at - s.start_ns) / 1e9:.3f} s")
        if len(t.time_gaps) > 5:
            lines.append(f"  time gap: {t.topic} ... {len(t.time_gaps) - 5} more")
    return "\n".join(lines)


def recover(rec: Recording, out: str | os.PathLike, config: WriterConfig = WriterConfig()) -> int:
    """Rewrite every readable message of ``rec`` into a finalized file ``out`` (same topics,
    schemas, QoS, times and sequences); returns the number of messages written."""
    topics = rec.topics()
    n = 0
    with RecordingWriter(out, config) as w:
        for m in rec.messages():
            info = topics.get(m.topic)
            ch = w.channels.get((m.topic, m.typename))
            if ch is None:
                ch = w.channel(m.topic, m.typename, qos_from_yaml(info.qos_yaml if info else ""),
                               type_hash=info.type_hash if info and info.type_hash else None,
                               schema_text=info.schema_text if info and info.schema_text else None)
            w.add(ch, m.data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns,
                  sequence=m.sequence)
            n += 1
    return n
