"""ROS 2 message types as CDR, without ROS.

One :class:`rosbags` type store serves the whole project: the ROS 2 Jazzy built-ins
(std, geometry, sensor, nav, visualization, diagnostic, rosgraph, tf2 ...) plus the
packages rosbags lacks, registered from the ``.msg`` files shipped in ``keyspace/msg``:
ackermann_msgs, vision_msgs, can_msgs, carla_msgs and our own icoil_msgs.

Payloads are plain ROS 2 CDR (little endian, 4-byte header ``00 01 00 00``), exactly what
rmw_zenoh puts on the wire, so ROS 2 tools decode them without a bridge.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

from .errors import MalformedPayloadError, UnknownTypeError

MSG_DIR = Path(__file__).parent / "msg"
#: Packages registered from keyspace/msg (their .msg text is the source of truth).
EXTRA_PACKAGES = ("ackermann_msgs", "vision_msgs", "can_msgs", "carla_msgs", "icoil_msgs")


def _shipped_msg_files() -> list[tuple[str, Path]]:
    files = []
    for pkg in EXTRA_PACKAGES:
        for path in sorted((MSG_DIR / pkg / "msg").glob("*.msg")):
            files.append((f"{pkg}/msg/{path.stem}", path))
    return files


@functools.cache
def typestore() -> Typestore:
    """The project's type store: ROS 2 Jazzy plus the shipped .msg packages."""
    store = get_typestore(Stores.ROS2_JAZZY)
    defs: dict[str, Any] = {}
    for name, path in _shipped_msg_files():
        defs.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    store.register(defs)
    return store


def msg_class(typename: str) -> type:
    """The dataclass for ``typename`` (``pkg/msg/Type``); raises :class:`UnknownTypeError`."""
    try:
        return typestore().types[typename]
    except KeyError:
        raise UnknownTypeError(f"unknown message type {typename!r}") from None


def _nested_types(desc: Any, known: dict, found: set[str]) -> None:
    """Collect the message type names (keys of ``known``) inside a rosbags field descriptor
    (NAME, ARRAY and SEQUENCE nodes nest as tuples)."""
    if isinstance(desc, str):
        if desc in known:
            found.add(desc)
    elif isinstance(desc, tuple):
        for part in desc:
            _nested_types(part, known, found)


@functools.cache
def prepare(typename: str) -> type:
    """Build the CDR (de)serializers of ``typename`` and of every type nested in it now, and
    return its class (raises :class:`UnknownTypeError`). rosbags generates and compiles them
    on a type's first use otherwise: on the emulated vcan HIL guest that was 27 % of the
    bridge's CPU in the episode's first 25 s, while the car started to move (docs/hil.md).
    Publishers and subscriptions call this when they are declared."""
    cls = msg_class(typename)
    store, todo, done = typestore(), [typename], set()
    while todo:
        name = todo.pop()
        if name in done:
            continue
        done.add(name)
        store.get_msgdef(name)
        nested: set[str] = set()
        for _, desc in store.fielddefs[name][1]:
            _nested_types(desc, store.fielddefs, nested)
        todo.extend(nested - done)
    return cls


def known_types() -> list[str]:
    """Every message type name the store knows, sorted."""
    return sorted(typestore().fielddefs)


def shipped_types() -> list[str]:
    """The type names registered from keyspace/msg."""
    return [name for name, _ in _shipped_msg_files()]


def typename_of(msg: Any) -> str:
    """``pkg/msg/Type`` of a message object."""
    try:
        return msg.__msgtype__
    except AttributeError:
        raise UnknownTypeError(f"{type(msg).__name__} is not a ROS message object") from None


def serialize(msg: Any) -> bytes:
    """ROS 2 CDR bytes of a message object (as ``bytes``: zenoh's put rejects memoryview)."""
    return bytes(typestore().serialize_cdr(msg, typename_of(msg)))


def deserialize(data: bytes | bytearray | memoryview, typename: str) -> Any:
    """Decode CDR ``data`` as ``typename``; raises :class:`MalformedPayloadError` on bad bytes."""
    msg_class(typename)
    raw = bytes(data)
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise MalformedPayloadError(
            f"payload of {len(raw)} bytes has no CDR encapsulation header for {typename}"
        )
    try:
        return typestore().deserialize_cdr(raw, typename)
    except Exception as exc:  # rosbags raises struct.error, IndexError, ValueError ...
        raise MalformedPayloadError(f"payload does not decode as {typename}: {exc}") from exc


@functools.cache
def rihs01(typename: str) -> str:
    """The REP-2016 type hash, ``RIHS01_<64 hex>``, as ROS 2 Jazzy computes it."""
    msg_class(typename)
    return typestore().hash_rihs01(typename)


@functools.cache
def dds_type_name(typename: str) -> str:
    """The DDS-mangled name rmw_zenoh uses in keys: ``std_msgs::msg::dds_::String_``."""
    pkg, kind, name = _split(typename)
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_from_dds(dds_name: str) -> str:
    """Inverse of :func:`dds_type_name`."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise UnknownTypeError(f"{dds_name!r} is not a DDS-mangled ROS type name")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@functools.cache
def msgdef(typename: str) -> str:
    """The concatenated ``ros2msg`` definition text (for MCAP schemas)."""
    msg_class(typename)
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text


def _split(typename: str) -> tuple[str, str, str]:
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise UnknownTypeError(f"{typename!r} is not of the form pkg/msg/Type")
    return parts[0], parts[1], parts[2]
