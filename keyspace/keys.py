"""rmw_zenoh key expressions, liveliness tokens and publication attachments.

These follow ROS 2 Jazzy's rmw_zenoh exactly, so a ROS 2 machine on rmw_zenoh sees our
traffic with no bridge:

* data key: ``<domain>/<topic without leading '/'>/<pkg>::msg::dds_::<Type>_/RIHS01_<hash>``
* liveliness tokens: ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS|SS|SC>/``
  ``<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`` with ``/`` mangled to ``%``
  and empty enclave or namespace written ``%``
* attachment: int64 sequence (from 1), int64 source time (ns since the epoch), then the
  16-byte publisher GID as a zenoh-ext sequence (one length byte, 16): 33 bytes in all
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from enum import IntEnum

from .errors import AttachmentError, InvalidNameError, KeyFormatError
from .types import dds_type_name, rihs01, ros_type_from_dds

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_ATTACHMENT = struct.Struct("<qqB16s")

_NAME_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_TOPIC_TOKEN = re.compile(r"^[A-Za-z0-9_]+$")


class Reliability(IntEnum):
    """rmw_qos_reliability_policy_e values."""

    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):
    """rmw_qos_durability_policy_e values."""

    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):
    """rmw_qos_history_policy_e values."""

    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True, kw_only=True)
class QosProfile:
    """The QoS fields rmw_zenoh encodes in liveliness tokens (defaults: reliable, volatile,
    keep last 10, like rclcpp's default)."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 10

    def to_keyexpr(self) -> str:
        """rmw_zenoh's compact form: default values are left empty (``::,10:,:,:,,``)."""
        rel = "" if self.reliability == Reliability.RELIABLE else str(int(self.reliability))
        dur = "" if self.durability == Durability.VOLATILE else str(int(self.durability))
        hist = "" if self.history == History.KEEP_LAST else str(int(self.history))
        # deadline, lifespan and liveliness are left at their defaults (empty)
        return f"{rel}:{dur}:{hist},{self.depth}:,:,:,,"

    @classmethod
    def from_keyexpr(cls, text: str) -> "QosProfile":
        parts = text.split(":")
        if len(parts) < 3 or "," not in parts[2]:
            raise KeyFormatError(f"not an rmw_zenoh QoS string: {text!r}")
        hist, depth = parts[2].split(",", 1)
        try:
            return cls(
                reliability=Reliability(int(parts[0])) if parts[0] else Reliability.RELIABLE,
                durability=Durability(int(parts[1])) if parts[1] else Durability.VOLATILE,
                history=History(int(hist)) if hist else History.KEEP_LAST,
                depth=int(depth) if depth else 0,
            )
        except ValueError as exc:
            raise KeyFormatError(f"not an rmw_zenoh QoS string: {text!r}") from exc


#: Sensor data (cameras, BEV): best effort, keep last 5, as rclcpp's SensorDataQoS.
SENSOR_QOS = QosProfile(reliability=Reliability.BEST_EFFORT, depth=5)
DEFAULT_QOS = QosProfile()


def validate_topic(topic: str) -> str:
    """Return the fully qualified topic name, or raise :class:`InvalidNameError`."""
    if not topic.startswith("/"):
        raise InvalidNameError(f"topic {topic!r} must be absolute (start with '/')")
    tokens = topic[1:].split("/")
    if topic == "/" or not all(_TOPIC_TOKEN.match(t) for t in tokens) or tokens[0][0].isdigit():
        raise InvalidNameError(
            f"topic {topic!r} is not a valid ROS 2 name (tokens of [A-Za-z0-9_], no '//',"
            " not starting with a digit)"
        )
    return topic


def validate_namespace(namespace: str) -> str:
    """Normalise a namespace to ``/`` or ``/a/b``; raise :class:`InvalidNameError`."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    if ns != "/":
        validate_topic(ns)
    return ns


def validate_node_name(name: str) -> str:
    if not _NAME_TOKEN.match(name):
        raise InvalidNameError(f"node name {name!r} is not a valid ROS 2 name ([A-Za-z_][A-Za-z0-9_]*)")
    return name


def join(namespace: str, name: str) -> str:
    """Resolve ``name`` (relative or absolute) under ``namespace``: ``join('/twin', 'odom')``."""
    if name.startswith("/"):
        return validate_topic(name)
    ns = validate_namespace(namespace)
    return validate_topic(("" if ns == "/" else ns) + "/" + name)


def data_key(domain_id: int, topic: str, typename: str) -> str:
    """The rmw_zenoh data key of ``topic`` carrying ``typename``."""
    validate_topic(topic)
    return f"{int(domain_id)}/{topic[1:]}/{dds_type_name(typename)}/{rihs01(typename)}"


@dataclass(frozen=True)
class DataKey:
    domain_id: int
    topic: str
    typename: str
    type_hash: str


def parse_data_key(key: str) -> DataKey:
    """Split a data key back into domain, topic, ROS type name and type hash."""
    parts = str(key).split("/")
    if len(parts) < 4 or not parts[0].isdigit() or not parts[-1].startswith("RIHS01_"):
        raise KeyFormatError(f"not an rmw_zenoh data key: {key!r}")
    return DataKey(
        domain_id=int(parts[0]),
        topic="/" + "/".join(parts[1:-2]),
        typename=ros_type_from_dds(parts[-2]),
        type_hash=parts[-1],
    )


def mangle(name: str) -> str:
    """rmw_zenoh name mangling: ``/`` becomes ``%``; empty becomes ``%``."""
    return name.replace("/", "%") if name and name != "/" else "%"


def demangle(name: str) -> str:
    return "" if name == "%" else name.replace("%", "/")


class EntityKind:
    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "") -> str:
    """Liveliness token of a node (its entity id repeats the node id)."""
    return (f"{ADMIN_SPACE}/{int(domain_id)}/{zid}/{node_id}/{node_id}/{EntityKind.NODE}/"
            f"{mangle(enclave)}/{mangle(validate_namespace(namespace))}/{validate_node_name(node)}")


def entity_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str,
                 namespace: str, node: str, topic: str, typename: str,
                 qos: QosProfile = DEFAULT_QOS, enclave: str = "") -> str:
    """Liveliness token of a publisher (``MP``) or subscription (``MS``)."""
    validate_topic(topic)
    return (f"{ADMIN_SPACE}/{int(domain_id)}/{zid}/{node_id}/{entity_id}/{kind}/"
            f"{mangle(enclave)}/{mangle(validate_namespace(namespace))}/{validate_node_name(node)}/"
            f"{mangle(topic)}/{dds_type_name(typename)}/{rihs01(typename)}/{qos.to_keyexpr()}")


@dataclass(frozen=True)
class GraphEntity:
    """A liveliness token parsed back (what `ros2 node/topic list` would learn from it)."""

    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str | None = None
    typename: str | None = None
    type_hash: str | None = None
    qos: QosProfile | None = None


def parse_token(token: str) -> GraphEntity:
    parts = str(token).split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(p == "" for p in parts):
        raise KeyFormatError(f"not an rmw_zenoh liveliness token: {token!r}")
    kind = parts[5]
    base = dict(domain_id=int(parts[1]), zid=parts[2], node_id=int(parts[3]),
                entity_id=int(parts[4]), kind=kind, enclave=demangle(parts[6]),
                namespace=demangle(parts[7]) or "/", node=parts[8])
    if kind == EntityKind.NODE:
        return GraphEntity(**base)
    if len(parts) != 13:
        raise KeyFormatError(f"entity token without topic fields: {token!r}")
    return GraphEntity(**base, topic=demangle(parts[9]), typename=ros_type_from_dds(parts[10]),
                       type_hash=parts[11], qos=QosProfile.from_keyexpr(parts[12]))


@dataclass(frozen=True)
class Attachment:
    """The metadata rmw_zenoh attaches to every publication."""

    sequence: int
    source_time_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise AttachmentError(f"GID must be {GID_SIZE} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.source_time_ns, GID_SIZE, self.gid)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview | None) -> "Attachment":
        if data is None:
            raise AttachmentError("publication carries no attachment")
        raw = bytes(data)
        if len(raw) != ATTACHMENT_SIZE:
            raise AttachmentError(f"attachment of {len(raw)} bytes, expected {ATTACHMENT_SIZE}")
        seq, ts, n, gid = _ATTACHMENT.unpack(raw)
        if n != GID_SIZE:
            raise AttachmentError(f"attachment GID length byte is {n}, expected {GID_SIZE}")
        return cls(sequence=seq, source_time_ns=ts, gid=gid)
