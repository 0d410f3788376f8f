"""Writing ROS 2 MCAP files (the format of :mod:`replay.format`) with the ``mcap`` Writer.

:class:`RecordingWriter` is the recorder's file side, also used by ``inspect --recover``:
no sockets, no threads. It registers a schema once per type and a channel once per
(topic, type), writes each message's CDR bytes untouched, and closes a chunk every
``chunk_size_bytes`` (uncompressed) or ``chunk_period_s`` (by ``now_ns``) so that a process
killed mid-run leaves every chunk but the last on disk.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from keyspace.keys import DEFAULT_QOS, QosProfile
from keyspace.types import msgdef, rihs01

from . import format as fmt
from .errors import RecorderError

log = logging.getLogger(__name__)

LIBRARY = "icoil-replay (mcap python)"


@dataclass
class ChannelInfo:
    """One written channel and its running statistics."""

    channel_id: int
    topic: str
    typename: str
    type_hash: str
    qos_yaml: str
    count: int = 0
    bytes: int = 0
    first_log_ns: int | None = None
    last_log_ns: int | None = None


@dataclass(frozen=True, kw_only=True)
class WriterConfig:
    chunk_size_bytes: int = fmt.DEFAULT_CHUNK_SIZE_BYTES
    chunk_period_s: float = fmt.DEFAULT_CHUNK_PERIOD_S
    compression: str = "zstd"  # "zstd", "lz4" or "none"
    bag_dir: bool = False       # also write metadata.yaml beside the file (a rosbag2 folder)


@dataclass
class _Pending:
    bytes: int = 0
    since_ns: int = field(default_factory=time.time_ns)


class RecordingWriter:
    """An open ROS 2 MCAP file. ``add()`` messages, then ``close()`` (summary, index)."""

    def __init__(self, path: str | os.PathLike, config: WriterConfig = WriterConfig(),
                 *, now_ns: int | None = None):
        self.path = Path(path)
        self.config = config
        compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                       "none": CompressionType.NONE}[config.compression]
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecorderError(f"cannot write {self.path}: {exc}") from exc
        # the mcap Writer's own chunk limit is set high: chunks are closed by flush() below
        self._writer = Writer(self._file, chunk_size=max(64 * config.chunk_size_bytes, 1 << 30),
                              compression=compression)
        self._writer.start(profile=fmt.PROFILE, library=LIBRARY)
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self.channels: dict[tuple[str, str], ChannelInfo] = {}
        self._pending = _Pending(since_ns=time.time_ns() if now_ns is None else now_ns)
        self.chunks_written = 0
        self.closed = False

    def channel(self, topic: str, typename: str, qos: QosProfile = DEFAULT_QOS,
                type_hash: str | None = None, schema_text: str | None = None) -> ChannelInfo:
        """The channel of (topic, typename), registering schema and channel on first use."""
        key = (topic, typename)
        info = self.channels.get(key)
        if info is not None:
            return info
        if typename not in self._schemas:
            text = schema_text if schema_text is not None else msgdef(typename)
            self._schemas[typename] = self._writer.register_schema(
                name=typename, encoding=fmt.SCHEMA_ENCODING, data=text.encode())
        thash = type_hash or rihs01(typename)
        qy = fmt.qos_yaml(qos)
        cid = self._writer.register_channel(
            topic=topic, message_encoding=fmt.MESSAGE_ENCODING, schema_id=self._schemas[typename],
            metadata={"offered_qos_profiles": qy, "topic_type_hash": thash})
        info = ChannelInfo(cid, topic, typename, thash, qy)
        self.channels[key] = info
        return info

    def add(self, info: ChannelInfo, data: bytes, *, log_time_ns: int, publish_time_ns: int,
            sequence: int, now_ns: int | None = None) -> None:
        """Write one message (``data``: CDR bytes as received) on a channel from :meth:`channel`."""
        if self.closed:
            raise RecorderError("writer is closed")
        self._writer.add_message(info.channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(publish_time_ns),
                                 sequence=int(sequence) & 0xFFFFFFFF)
        info.count += 1
        info.bytes += len(data)
        if info.first_log_ns is None:
            info.first_log_ns = log_time_ns
        info.last_log_ns = log_time_ns
        self._pending.bytes += len(data) + 31
        self.maybe_flush(now_ns)

    def maybe_flush(self, now_ns: int | None = None) -> bool:
        """Close the chunk in progress if it is full or old; returns whether it did."""
        now = time.time_ns() if now_ns is None else now_ns
        if self._pending.bytes == 0:
            self._pending.since_ns = now
            return False
        if (self._pending.bytes >= self.config.chunk_size_bytes
                or now - self._pending.since_ns >= self.config.chunk_period_s * 1e9):
            self._writer.flush()  # finishes the chunk and flushes the file
            self.chunks_written += 1
            self._pending = _Pending(since_ns=now)
            return True
        return False

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self.channels.values())

    def close(self) -> None:
        """Write the last chunk, the rosbag2 metadata record, summary and footer."""
        if self.closed:
            return
        self.closed = True
        if self._pending.bytes:
            self.chunks_written += 1
        firsts = [c.first_log_ns for c in self.channels.values() if c.first_log_ns is not None]
        lasts = [c.last_log_ns for c in self.channels.values() if c.last_log_ns is not None]
        meta = fmt.bag_metadata(
            relative_path=self.path.name, start_ns=min(firsts, default=0),
            end_ns=max(lasts, default=0),
            topics=[(c.topic, c.typename, c.qos_yaml, c.type_hash, c.count)
                    for c in self.channels.values()])
        try:
            self._writer.add_metadata("rosbag2", {"serialized_metadata": fmt.dump_yaml(meta),
                                                  "ROS_DISTRO": fmt.ROS_DISTRO})
            self._writer.finish()
        finally:
            self._file.close()
        if self.config.bag_dir:
            (self.path.parent / "metadata.yaml").write_text(
                fmt.dump_yaml(meta, wrap="rosbag2_bagfile_information"), encoding="utf-8")
        log.info("closed %s: %d messages on %d channels, %d chunks", self.path,
                 self.message_count, len(self.channels), self.chunks_written)

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
