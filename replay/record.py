"""``icoil record``'s core: every data key under ``<domain>/**`` into a ROS 2 MCAP file.

The Zenoh callback only copies the sample into a bounded queue (overflow is counted as a
drop); a writer thread decodes the attachment, counts sequence gaps per publisher and
writes the CDR bytes as they arrived (no re-serialization) through
:class:`~replay.writer.RecordingWriter`.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import zenoh

from keyspace import topics as contract
from keyspace.errors import AttachmentError, KeyFormatError, UnknownTypeError
from keyspace.graph import GraphView
from keyspace.keys import ADMIN_SPACE, DEFAULT_QOS, Attachment, EntityKind, QosProfile, parse_data_key
from keyspace.ratelimit import RateLimitedLog

from .errors import RecorderError
from .format import TopicFilter
from .gaps import SequenceTracker
from .writer import RecordingWriter, WriterConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RecorderConfig:
    """``topics``: exact names, prefixes or globs (empty: all). The queue between the Zenoh
    callback and the writer holds at most ``queue_max_messages`` / ``queue_max_bytes``."""

    topics: tuple[str, ...] = ()
    queue_max_messages: int = 20_000
    queue_max_bytes: int = 512 * 1024 * 1024
    writer: WriterConfig = field(default_factory=WriterConfig)


class _Item(NamedTuple):
    topic: str
    typename: str
    type_hash: str
    receive_ns: int
    payload: bytes
    attachment: bytes | None


@dataclass
class TopicStats:
    topic: str
    typename: str
    count: int
    bytes: int
    drops: int
    overflow: int
    reordered: int
    publishers: int


class Recorder:
    """Records the key space of ``domain_id`` on ``session`` into ``path`` until :meth:`close`.

    Use as a context manager. ``stats()`` may be called at any time from any thread.
    """

    def __init__(self, session: zenoh.Session, path: str | os.PathLike, *, domain_id: int = 0,
                 config: RecorderConfig = RecorderConfig()):
        self.config = config
        self.domain_id = domain_id
        self._filter = TopicFilter.of(config.topics)
        self.writer = RecordingWriter(path, config.writer)
        self.tracker = SequenceTracker()
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._queued_msgs = 0
        self._queued_bytes = 0
        self._overflow: Counter[str] = Counter()
        self.ignored_keys = 0       # keys that are not rmw_zenoh data keys, admin space included
        self.filtered_out = 0       # data keys not selected by --topics
        self.missing_attachment = 0
        self.unknown_types: Counter[str] = Counter()
        self.write_errors = 0
        self._warn = RateLimitedLog(log, period_s=2.0)
        self._closed = False
        self._graph = GraphView(session, domain_id)
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()
        try:
            self._sub = session.declare_subscriber(f"{domain_id}/**", self._on_sample)
        except Exception as exc:
            self._queue.put(None)
            self._thread.join()
            self.writer.close()
            self._graph.close()
            raise RecorderError(f"cannot subscribe to {domain_id}/**: {exc}") from exc

    # --- Zenoh callback thread: copy and enqueue, nothing else -----------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        if key.startswith(ADMIN_SPACE) or key.startswith("@"):
            self.ignored_keys += 1
            return
        try:
            dk = parse_data_key(key)
        except (KeyFormatError, UnknownTypeError):
            self.ignored_keys += 1
            return
        if not self._filter(dk.topic):
            self.filtered_out += 1
            return
        payload = sample.payload.to_bytes()
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._lock:
            if (self._queued_msgs >= self.config.queue_max_messages
                    or self._queued_bytes + len(payload) > self.config.queue_max_bytes):
                self._overflow[dk.topic] += 1
                self._warn.warning("recorder queue full: %s sample dropped", dk.topic)
                return
            self._queued_msgs += 1
            self._queued_bytes += len(payload)
        self._queue.put(_Item(dk.topic, dk.typename, dk.type_hash, now, payload, att))

    # --- writer thread -------------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                self._safe(self.writer.maybe_flush)
                continue
            if item is None:
                return
            with self._lock:
                self._queued_msgs -= 1
                self._queued_bytes -= len(item.payload)
            self._safe(self._write, item)

    def _safe(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a bad sample or a full disk must not end the recording
            self.write_errors += 1
            self._warn.error("recorder write failed (%d so far): %s: %s", self.write_errors,
                             type(exc).__name__, exc)

    def _write(self, item: _Item) -> None:
        try:
            att = Attachment.decode(item.attachment)
            seq, pub_ns, gid = att.sequence, att.source_time_ns, att.gid
        except AttachmentError:
            self.missing_attachment += 1
            seq, pub_ns, gid = 0, item.receive_ns, None
        self.tracker.observe(item.topic, gid, seq if gid is not None else None)
        info = self.writer.channels.get((item.topic, item.typename))
        try:
            if info is None:
                info = self.writer.channel(item.topic, item.typename, self._qos_for(item.topic),
                                           type_hash=item.type_hash)
        except UnknownTypeError:
            self.unknown_types[item.typename] += 1
            self._warn.warning("%s: type %s unknown to the type store; not recorded",
                               item.topic, item.typename)
            return
        self.writer.add(info, item.payload, log_time_ns=item.receive_ns, publish_time_ns=pub_ns,
                        sequence=seq)

    def _qos_for(self, topic: str) -> QosProfile:
        """The publisher's QoS from its liveliness token, else the topic contract's."""
        for e in self._graph.entities():
            if e.kind == EntityKind.PUBLISHER and e.topic == topic and e.qos is not None:
                return e.qos
        for spec in contract.ALL:
            try:
                names = {spec.resolve(ns, cam) for ns in _namespace_of(topic)
                         for cam in (("front", "rear", "left", "right") if "{camera}" in spec.name
                                     else (None,))}
            except Exception:
                continue
            if topic in names:
                return spec.qos
        return DEFAULT_QOS

    # --- results ---------------------------------------------------------------------------
    def stats(self) -> list[TopicStats]:
        """Per-topic counts and drops (sequence gaps + queue overflow), sorted by topic."""
        with self._lock:
            overflow = dict(self._overflow)
        by_topic: dict[str, TopicStats] = {}
        for (topic, typename), ch in sorted(self.writer.channels.items()):
            d = self.tracker.topics.get(topic)
            by_topic[topic] = TopicStats(topic, typename, ch.count, ch.bytes, d.gaps if d else 0,
                                         overflow.get(topic, 0), d.reordered if d else 0,
                                         len(d.publishers) if d else 0)
        for topic, n in overflow.items():
            if topic not in by_topic:
                by_topic[topic] = TopicStats(topic, "?", 0, 0, 0, n, 0, 0)
        return [by_topic[t] for t in sorted(by_topic)]

    def total_drops(self) -> int:
        return sum(s.drops + s.overflow for s in self.stats())

    @property
    def message_count(self) -> int:
        return self.writer.message_count

    def close(self) -> None:
        """Stop receiving, write what is queued, and finalize the file (summary, index)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._queue.put(None)
        self._thread.join()
        self._graph.close()
        self.writer.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _namespace_of(topic: str) -> list[str]:
    """Candidate vehicle namespaces of a topic: every proper prefix, and the root."""
    parts = topic.strip("/").split("/")
    return ["/"] + ["/" + "/".join(parts[:i]) for i in range(1, len(parts))]
