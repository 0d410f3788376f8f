"""The ROS graph as rmw_zenoh sees it: nodes and topics from liveliness tokens."""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from .errors import KeyFormatError
from .keys import ADMIN_SPACE, EntityKind, GraphEntity, parse_token

log = logging.getLogger(__name__)


class GraphView:
    """Live view of ``@ros2_lv/<domain>/**``: what ``ros2 node list`` / ``topic list`` show."""

    def __init__(self, session: zenoh.Session, domain_id: int = 0):
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._tokens: dict[str, GraphEntity] = {}
        self.invalid = 0
        self._sub = session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{domain_id}/**", self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._tokens.pop(key, None)
            else:
                try:
                    self._tokens[key] = parse_token(key)
                except KeyFormatError:
                    self.invalid += 1
                    return
            self._cond.notify_all()

    def entities(self) -> list[GraphEntity]:
        with self._lock:
            return list(self._tokens.values())

    def tokens(self) -> list[str]:
        with self._lock:
            return sorted(self._tokens)

    def nodes(self) -> list[str]:
        """Fully qualified node names (``/twin/twin``)."""
        return sorted({_fqn(e.namespace, e.node) for e in self.entities() if e.kind == EntityKind.NODE})

    def topics(self) -> dict[str, set[str]]:
        """Topic -> the types published or subscribed on it (``ros2 topic list -t``)."""
        out: dict[str, set[str]] = {}
        for e in self.entities():
            if e.topic is not None:
                out.setdefault(e.topic, set()).add(e.typename)
        return out

    def wait_for(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))
            return True

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception as exc:  # session already closed
            log.debug("graph view close: %s", exc)


def _fqn(namespace: str, node: str) -> str:
    return ("" if namespace in ("", "/") else namespace) + "/" + node


def wait_for_endpoints(session: zenoh.Session, domain_id: int, wanted: list[tuple[str, str]], timeout_s: float,
                       alive=lambda: True) -> list[tuple[str, str]]:
    """Wait until the graph has every (EntityKind, topic) in ``wanted`` (e.g. a subscription to
    ``/twin/parking/task``), up to ``timeout_s`` or until ``alive()`` turns false (a child process
    died). Returns what is still missing (empty: all there). Launchers use this instead of a fixed
    sleep: a node that loads a model first declares its endpoints seconds later, and a sample
    published before its subscription exists is not delivered to it."""
    graph = GraphView(session, domain_id)
    try:
        def missing(g: GraphView) -> list[tuple[str, str]]:
            have = {(e.kind, e.topic) for e in g.entities() if e.topic is not None}
            return [w for w in wanted if w not in have]

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and alive():
            if graph.wait_for(lambda g: not missing(g), min(0.5, max(0.0, deadline - time.monotonic()))):
                return []
        return missing(graph)
    finally:
        graph.close()
