"""Typed nodes, publishers and subscriptions on the key space.

A :class:`Node` is what a ROS 2 user would call a node: a name under a namespace, with
publishers and subscriptions whose keys, attachments and liveliness tokens are rmw_zenoh's,
so ``ros2 node list`` / ``ros2 topic list`` on an rmw_zenoh machine list them.

Subscriptions never die of a bad sample: a payload that does not decode, or a callback
that raises, is counted, logged at a limited rate, and the next sample is handled.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from . import keys
from .errors import AttachmentError, KeyspaceError, MalformedPayloadError, SessionError
from .keys import DEFAULT_QOS, Attachment, EntityKind, QosProfile, Reliability
from .ratelimit import RateLimitedLog
from .session import SessionConfig, close_session, open_session
from .types import deserialize, prepare, serialize, typename_of

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MessageInfo:
    """Metadata of a received message (what rmw_zenoh's take_with_info gives)."""

    key: str
    sequence: int | None
    source_time_ns: int | None
    receive_time_ns: int
    publisher_gid: bytes | None


Callback = Callable[[Any, MessageInfo], None]


class Publisher:
    """Publishes message objects of one type on one topic."""

    def __init__(self, node: "Node", topic: str, typename: str, qos: QosProfile):
        prepare(typename)  # serializers built now, not on the first message
        self.node, self.topic, self.typename, self.qos = node, topic, typename, qos
        self.key = keys.data_key(node.domain_id, topic, typename)
        self.gid = os.urandom(keys.GID_SIZE)
        self.sequence = 0
        self._lock = threading.Lock()
        congestion = (zenoh.CongestionControl.DROP if qos.reliability == Reliability.BEST_EFFORT
                      else zenoh.CongestionControl.BLOCK)
        self._pub = node.session.declare_publisher(self.key, congestion_control=congestion)
        self.entity_id = node._next_entity_id()
        self._token = node._declare_token(keys.entity_token(
            node.domain_id, node.zid, node.node_id, self.entity_id, EntityKind.PUBLISHER,
            node.namespace, node.name, topic, typename, qos))

    def publish(self, msg: Any, source_time_ns: int | None = None) -> int:
        """Serialize and put ``msg``; returns its sequence number (from 1)."""
        if typename_of(msg) != self.typename:
            raise KeyspaceError(f"{self.topic} carries {self.typename}, not {typename_of(msg)}")
        return self.publish_cdr(serialize(msg), source_time_ns)

    def publish_cdr(self, payload: bytes, source_time_ns: int | None = None) -> int:
        """Put already-serialized CDR bytes (replay uses this)."""
        with self._lock:
            self.sequence += 1
            seq = self.sequence
            att = Attachment(seq, time.time_ns() if source_time_ns is None else int(source_time_ns),
                             self.gid)
            self._pub.put(bytes(payload), attachment=att.encode())
        return seq

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._token.undeclare()
        with contextlib.suppress(Exception):
            self._pub.undeclare()


class Subscription:
    """Receives one topic as decoded message objects.

    ``callback(msg, info)`` runs on a Zenoh thread for every good sample, or, with
    ``latest_only=True``, on this subscription's own thread for the newest sample only
    (older ones are dropped: right for camera frames to a slow consumer). Without a
    callback, use :meth:`latest` and :meth:`wait`.
    """

    def __init__(self, node: "Node", topic: str, typename: str, callback: Callback | None,
                 qos: QosProfile, latest_only: bool):
        prepare(typename)  # serializers built now, not on the first message
        self.node, self.topic, self.typename, self.qos = node, topic, typename, qos
        self.key = keys.data_key(node.domain_id, topic, typename)
        self.callback = callback
        self.received = 0
        self.malformed = 0
        self.callback_errors = 0
        self.missing_attachment = 0
        self.last_error: str | None = None
        self._latest: tuple[Any, MessageInfo] | None = None
        self._cond = threading.Condition()
        self._warn = RateLimitedLog(log, period_s=2.0)
        self._closed = False
        self._thread: threading.Thread | None = None
        if latest_only:
            self._ring = zenoh.handlers.RingChannel(1)
            self._sub = node.session.declare_subscriber(self.key, self._ring)
            self._thread = threading.Thread(target=self._drain, name=f"sub{topic}", daemon=True)
            self._thread.start()
        else:
            self._sub = node.session.declare_subscriber(self.key, self._on_sample)
        self.entity_id = node._next_entity_id()
        self._token = node._declare_token(keys.entity_token(
            node.domain_id, node.zid, node.node_id, self.entity_id, EntityKind.SUBSCRIPTION,
            node.namespace, node.name, topic, typename, qos))

    def _drain(self) -> None:
        while not self._closed:
            try:
                sample = self._sub.recv()  # blocks without the GIL; raises once undeclared
            except Exception:
                return
            self._on_sample(sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            msg = deserialize(sample.payload.to_bytes(), self.typename)
        except MalformedPayloadError as exc:
            self._count_bad("malformed", str(exc))
            return
        try:
            att = Attachment.decode(sample.attachment.to_bytes() if sample.attachment else None)
            info = MessageInfo(str(sample.key_expr), att.sequence, att.source_time_ns, now, att.gid)
        except AttachmentError:
            self.missing_attachment += 1
            info = MessageInfo(str(sample.key_expr), None, None, now, None)
        with self._cond:
            self.received += 1
            self._latest = (msg, info)
            self._cond.notify_all()
        if self.callback is not None:
            try:
                self.callback(msg, info)
            except Exception as exc:  # a bad message must not end the subscription
                self._count_bad("callback", f"{type(exc).__name__}: {exc}")

    def _count_bad(self, what: str, reason: str) -> None:
        if what == "malformed":
            self.malformed += 1
        else:
            self.callback_errors += 1
        self.last_error = reason
        self._warn.warning("%s: %s sample dropped (%d so far): %s", self.topic, what,
                           self.malformed + self.callback_errors, reason)

    def latest(self) -> tuple[Any, MessageInfo] | None:
        """The newest decoded message and its info, or None."""
        with self._cond:
            return self._latest

    def wait(self, timeout_s: float, after: int | None = None) -> tuple[Any, MessageInfo] | None:
        """Block until more than ``after`` messages (default: the count now) have arrived."""
        with self._cond:
            target = self.received if after is None else after
            if not self._cond.wait_for(lambda: self.received > target, timeout=timeout_s):
                return None
            return self._latest

    def stats(self) -> dict[str, int]:
        return {"received": self.received, "malformed": self.malformed,
                "callback_errors": self.callback_errors,
                "missing_attachment": self.missing_attachment}

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(Exception):
            self._token.undeclare()
        with contextlib.suppress(Exception):
            self._sub.undeclare()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


class Node:
    """A ROS 2-style node on the key space. Use as a context manager.

    ``namespace`` resolves relative topic names (``odom`` -> ``/twin/odom``). Give
    ``session`` to share one Zenoh session between nodes of a process; otherwise the node
    opens its own from ``config`` (default: :meth:`SessionConfig.from_env`) and closes it.
    """

    _ids_lock = threading.Lock()
    _ids: dict[int, itertools.count] = {}

    def __init__(self, name: str, namespace: str = "/", *, config: SessionConfig | None = None,
                 session: zenoh.Session | None = None, enclave: str = ""):
        self.name = keys.validate_node_name(name)
        self.namespace = keys.validate_namespace(namespace)
        self.enclave = enclave
        self.config = config or SessionConfig.from_env()
        self.domain_id = self.config.domain_id
        self._owns_session = session is None
        self.session = session if session is not None else open_session(self.config)
        self.zid = str(self.session.info.zid())
        self._entities: list[Publisher | Subscription] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._closed = False
        self.node_id = self._next_entity_id()
        self._node_token = self._declare_token(
            keys.node_token(self.domain_id, self.zid, self.node_id, self.namespace, self.name, enclave))

    # ids are counted per session, as rmw_zenoh counts them per context
    def _next_entity_id(self) -> int:
        with Node._ids_lock:
            counter = Node._ids.setdefault(id(self.session), itertools.count())
            return next(counter)

    def _declare_token(self, key: str) -> zenoh.LivelinessToken:
        self._check_open()
        token = self.session.liveliness().declare_token(key)
        self._tokens.append(token)
        return token

    def _check_open(self) -> None:
        if self._closed:
            raise SessionError(f"node {self.name} is closed")

    def resolve(self, topic: str) -> str:
        return keys.join(self.namespace, topic)

    def create_publisher(self, topic: str, typename: str, qos: QosProfile = DEFAULT_QOS) -> Publisher:
        self._check_open()
        pub = Publisher(self, self.resolve(topic), typename, qos)
        self._entities.append(pub)
        return pub

    def create_subscription(self, topic: str, typename: str, callback: Callback | None = None, *,
                            qos: QosProfile = DEFAULT_QOS, latest_only: bool = False) -> Subscription:
        self._check_open()
        sub = Subscription(self, self.resolve(topic), typename, callback, qos, latest_only)
        self._entities.append(sub)
        return sub

    def destroy(self, entity: Publisher | Subscription) -> None:
        entity.close()
        if entity in self._entities:
            self._entities.remove(entity)

    def close(self) -> None:
        if self._closed:
            return
        for entity in reversed(self._entities):
            entity.close()
        self._entities.clear()
        with contextlib.suppress(Exception):
            self._node_token.undeclare()
        self._closed = True
        if self._owns_session:
            close_session(self.session)
        with Node._ids_lock:
            if self._owns_session:
                Node._ids.pop(id(self.session), None)

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
