"""Reading recordings: ``open_recording(path) -> Recording``.

A finalized file is read through its index (``mcap`` SeekingReader, log-time order). A file
without summary or footer (the recorder was killed) is read with a non-seeking scan, in
file order, up to the last complete chunk; :meth:`Recording.recovery` says how much that was.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from keyspace.errors import MalformedPayloadError, UnknownTypeError
from keyspace.types import deserialize

from . import format as fmt
from .errors import CorruptRecordingError, NotRos2RecordingError, RecordingNotFoundError

log = logging.getLogger(__name__)


class RecordedMessage(NamedTuple):
    """One recorded message: times in ns (log = receive time, publish = source time)."""

    topic: str
    typename: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


class DecodedMessage(NamedTuple):
    topic: str
    typename: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    msg: Any


@dataclass
class TopicInfo:
    topic: str
    typename: str
    count: int = 0
    qos_yaml: str = ""
    type_hash: str = ""
    schema_text: str = ""


@dataclass
class Recovery:
    """What a read of the file found: ``complete`` = summary and footer present."""

    complete: bool
    messages: int = 0
    chunks: int = 0
    bytes_readable: int = 0
    file_bytes: int = 0
    error: str | None = None
    start_ns: int | None = None
    end_ns: int | None = None
    topics: dict[str, TopicInfo] = field(default_factory=dict)


class Recording:
    """A ROS 2 MCAP recording on disk. Cheap to open; every iteration re-reads the file."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if self.path.is_dir():  # a rosbag2 folder: its first .mcap
            files = sorted(self.path.glob("*.mcap"))
            if not files:
                raise RecordingNotFoundError(f"no .mcap file in {self.path}")
            self.path = files[0]
        if not self.path.exists():
            raise RecordingNotFoundError(f"no such recording: {self.path}")
        self._summary = None
        try:
            with open(self.path, "rb") as f:
                self._summary = SeekingReader(f).get_summary()
        except Exception as exc:  # no footer / summary: read it as a stream
            log.info("%s has no readable summary (%s); scanning it", self.path, exc)
        self.complete = self._summary is not None
        self._scan: Recovery | None = None
        if not self.complete:
            self._scan = self._scan_file()
        self._check_ros2()

    # --- metadata --------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> type, message count, QoS and type hash."""
        if self._scan is not None:
            return self._scan.topics
        s = self._summary
        out: dict[str, TopicInfo] = {}
        counts = s.statistics.channel_message_counts if s.statistics else {}
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            info = out.setdefault(ch.topic, TopicInfo(ch.topic, schema.name if schema else ""))
            info.count += counts.get(cid, 0)
            info.qos_yaml = ch.metadata.get("offered_qos_profiles", "")
            info.type_hash = ch.metadata.get("topic_type_hash", "")
            info.schema_text = schema.data.decode(errors="replace") if schema else ""
        return out

    def recovery(self) -> Recovery:
        """How much of the file is readable (a full scan for a complete file, too)."""
        if self._scan is None:
            self._scan = self._scan_file()
        return self._scan

    def time_range_ns(self) -> tuple[int, int] | None:
        if self.complete and self._summary.statistics and self._summary.statistics.message_count:
            st = self._summary.statistics
            return st.message_start_time, st.message_end_time
        r = self.recovery()
        return None if r.start_ns is None else (r.start_ns, r.end_ns)

    def _check_ros2(self) -> None:
        """A finalized file's channels must all be cdr (the scan checks a cut file's)."""
        channels = self._summary.channels.values() if self._summary else ()
        encodings = {c.message_encoding for c in channels}
        if encodings - {fmt.MESSAGE_ENCODING}:
            raise NotRos2RecordingError(f"{self.path}: channels encoded as {sorted(encodings)}, "
                                        "not ROS 2 cdr")

    # --- messages --------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RecordedMessage]:
        """Messages with ``start_ns <= log_time < end_ns`` on ``topics`` (names, prefixes or
        globs; None: all), in log-time order (file order for an unfinished file)."""
        want = fmt.TopicFilter.of(topics)
        if self.complete:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                for schema, channel, m in reader.iter_messages(
                        topics=[t for t in self.topics() if want(t)] if topics else None,
                        starting_at=start_ns, ending_before=end_ns, log_time_order=True):
                    yield RecordedMessage(channel.topic, schema.name if schema else "", m.log_time,
                                          m.publish_time, m.sequence, m.data)
            return
        for rec in self._stream_messages():
            if want(rec.topic) and (start_ns is None or rec.log_time_ns >= start_ns) and (
                    end_ns is None or rec.log_time_ns < end_ns):
                yield rec

    def decoded(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[DecodedMessage]:
        """As :meth:`messages`, each decoded into a rosbags message object. Messages that do
        not decode (unknown type, bad bytes) are skipped, counted in ``self.undecodable``."""
        self.undecodable = 0
        for m in self.messages(topics, start_ns, end_ns):
            try:
                msg = deserialize(m.data, m.typename)
            except (UnknownTypeError, MalformedPayloadError) as exc:
                self.undecodable += 1
                log.debug("%s: %s", m.topic, exc)
                continue
            yield DecodedMessage(m.topic, m.typename, m.log_time_ns, m.publish_time_ns, m.sequence, msg)

    # --- the non-seeking path ----------------------------------------------------------------
    def _records(self, scan: Recovery | None = None) -> Iterator[Any]:
        """Records in file order, chunks opened; stops quietly at the first unreadable byte."""
        with open(self.path, "rb") as f:
            reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 31)
            stream = reader._stream  # the byte count read so far (mcap has no public accessor)
            try:
                for rec in reader.records:
                    if isinstance(rec, Chunk):
                        inner = list(breakup_chunk(rec, validate_crc=True))
                        if scan is not None:
                            scan.chunks += 1
                        yield from inner
                    else:
                        yield rec
                    if scan is not None:
                        scan.bytes_readable = stream.count
                    if isinstance(rec, Footer):
                        return
            except Exception as exc:
                if scan is not None:
                    scan.error = f"{type(exc).__name__}: {exc}".rstrip(": ")
                log.info("%s: stopped reading at byte %s: %s", self.path,
                         scan.bytes_readable if scan else "?", exc)

    def _stream_messages(self) -> Iterator[RecordedMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                schema = schemas.get(ch.schema_id)
                yield RecordedMessage(ch.topic, schema.name if schema else "", rec.log_time,
                                      rec.publish_time, rec.sequence, rec.data)

    def _scan_file(self) -> Recovery:
        scan = Recovery(complete=self.complete, file_bytes=self.path.stat().st_size)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in self._records(scan):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                schema = schemas.get(rec.schema_id)
                info = scan.topics.setdefault(rec.topic, TopicInfo(rec.topic, schema.name if schema else ""))
                info.qos_yaml = rec.metadata.get("offered_qos_profiles", "")
                info.type_hash = rec.metadata.get("topic_type_hash", "")
                info.schema_text = schema.data.decode(errors="replace") if schema else ""
                if rec.message_encoding != fmt.MESSAGE_ENCODING:
                    raise NotRos2RecordingError(
                        f"{self.path}: channel {rec.topic} is {rec.message_encoding}, not cdr")
            elif isinstance(rec, Message) and rec.channel_id in channels:
                scan.messages += 1
                scan.topics[channels[rec.channel_id].topic].count += 1
                t = rec.log_time
                scan.start_ns = t if scan.start_ns is None else min(scan.start_ns, t)
                scan.end_ns = t if scan.end_ns is None else max(scan.end_ns, t)
        if scan.bytes_readable == 0 and scan.error:
            raise CorruptRecordingError(f"{self.path} is not a readable MCAP file: {scan.error}")
        return scan


def open_recording(path: str | os.PathLike) -> Recording:
    """Open a ROS 2 MCAP recording (finalized or cut short). Raises
    :class:`~replay.errors.RecordingNotFoundError` / :class:`CorruptRecordingError`."""
    return Recording(path)
