"""The recording format (DESIGN.md §7): what every file this package writes looks like.

* MCAP profile ``ros2``; one schema per message type, encoding ``ros2msg`` (the concatenated
  .msg text of :func:`keyspace.types.msgdef`); one channel per topic, message encoding
  ``cdr``; channel metadata ``offered_qos_profiles`` (YAML, as rosbag2 writes it) and
  ``topic_type_hash`` (``RIHS01_...``), as rosbag2's MCAP storage plugin (Jazzy) writes them.
* Chunks compressed with zstd, at most :data:`DEFAULT_CHUNK_SIZE_BYTES` uncompressed or
  :data:`DEFAULT_CHUNK_PERIOD_S` seconds, so a killed recorder loses at most the last chunk.
* Message ``log_time`` = receive time (ns since the epoch), ``publish_time`` = the source
  time of the rmw_zenoh attachment (ns; sim time in the twin), ``sequence`` = the
  attachment's sequence number (mod 2^32).
* A metadata record ``rosbag2`` with ``serialized_metadata`` (the bag's metadata.yaml body)
  and ``ROS_DISTRO``, as rosbag2 writes it.

This module also holds the topic filter shared by record and play.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from keyspace.keys import DEFAULT_QOS, Durability, History, QosProfile, Reliability

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
ROS_DISTRO = "jazzy"
BAG_VERSION = 9
DEFAULT_CHUNK_SIZE_BYTES = 1024 * 1024
DEFAULT_CHUNK_PERIOD_S = 1.0
#: RMW_DURATION_INFINITE as rosbag2 writes it in YAML
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


def qos_yaml(qos: QosProfile = DEFAULT_QOS) -> str:
    """``offered_qos_profiles`` for one publisher, in rosbag2's version-9 YAML form."""
    rel = {Reliability.RELIABLE: "reliable", Reliability.BEST_EFFORT: "best_effort"}.get(
        qos.reliability, "system_default")
    dur = {Durability.VOLATILE: "volatile", Durability.TRANSIENT_LOCAL: "transient_local"}.get(
        qos.durability, "system_default")
    hist = {History.KEEP_LAST: "keep_last", History.KEEP_ALL: "keep_all"}.get(
        qos.history, "system_default")
    inf = f"\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}"
    return (f"- history: {hist}\n  depth: {int(qos.depth)}\n  reliability: {rel}\n"
            f"  durability: {dur}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: automatic\n"
            f"  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false")


@dataclass(frozen=True)
class TopicFilter:
    """Selects topics by exact name, prefix (``/twin`` matches ``/twin/odom``) or glob
    (``/twin/camera/*/image_raw``). An empty filter selects everything."""

    patterns: tuple[str, ...] = ()

    @classmethod
    def of(cls, patterns: Iterable[str] | None) -> "TopicFilter":
        out: list[str] = []
        for p in patterns or ():
            out.extend(x.strip() for x in str(p).split(",") if x.strip())
        return cls(tuple(out))

    def __call__(self, topic: str) -> bool:
        if not self.patterns:
            return True
        for pat in self.patterns:
            if any(c in pat for c in "*?["):
                if fnmatch.fnmatchcase(topic, pat):
                    return True
            elif topic == pat or topic.startswith(pat.rstrip("/") + "/"):
                return True
        return False


def bag_metadata(*, relative_path: str, start_ns: int, end_ns: int,
                 topics: Sequence[tuple[str, str, str, str, int]]) -> dict:
    """The ``rosbag2_bagfile_information`` mapping (metadata.yaml, version 9) of one MCAP
    file; ``topics`` holds (name, type, qos yaml, type hash, message count)."""
    duration = max(0, end_ns - start_ns)
    count = sum(t[4] for t in topics)
    return {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [relative_path],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": typename, "serialization_format": "cdr",
                                "offered_qos_profiles": qos, "type_description_hash": thash},
             "message_count": n}
            for name, typename, qos, thash, n in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": relative_path, "starting_time": {"nanoseconds_since_epoch": start_ns},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": {"recorder": "icoil record"},
        "ros_distro": ROS_DISTRO,
    }


def dump_yaml(data: dict, wrap: str | None = None) -> str:
    """YAML text of ``data`` (optionally under one top-level key), block style."""
    from io import StringIO

    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    out = StringIO()
    yaml.dump({wrap: data} if wrap else data, out)
    return out.getvalue()


def qos_from_yaml(text: str) -> QosProfile:
    """The first offered QoS profile of an ``offered_qos_profiles`` string, in the fields
    rmw_zenoh carries (reliability, durability, history, depth); the default if unreadable."""
    if not text:
        return DEFAULT_QOS
    try:
        from rosbags.rosbag2.metadata import parse_qos

        q = parse_qos(text)[0]
        return QosProfile(
            reliability=Reliability.BEST_EFFORT if q.reliability.value == 2 else Reliability.RELIABLE,
            durability=Durability.TRANSIENT_LOCAL if q.durability.value == 1 else Durability.VOLATILE,
            history=History.KEEP_ALL if q.history.value == 2 else History.KEEP_LAST,
            depth=int(q.depth) or DEFAULT_QOS.depth)
    except Exception:
        return DEFAULT_QOS
