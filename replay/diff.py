"""Building blocks of ``icoil resim``: the recorded inputs frame by frame, and a field-by-field
diff of two command streams that reports the first divergence.

A *frame* closes at each message of the frame topic (``<ns>/odom`` by default: one per
control frame in the twin); it carries the newest message of every input topic received up
to and including it, in log-time order, exactly what a controller had seen at that moment.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from .reader import DecodedMessage, Recording


@dataclass(frozen=True)
class Frame:
    """One control frame: ``index`` from 0, ``time_ns`` = log time of the frame message,
    ``stamp_ns`` = its publish (source) time, ``inputs`` = topic -> newest message so far,
    ``new`` = the topics that got a message in this frame."""

    index: int
    time_ns: int
    stamp_ns: int
    inputs: dict[str, DecodedMessage]
    new: frozenset[str]


def frames(rec: Recording, frame_topic: str, topics: Iterable[str] | None = None) -> Iterator[Frame]:
    """Yield the recorded inputs frame by frame, in order (see the module docstring)."""
    latest: dict[str, DecodedMessage] = {}
    new: set[str] = set()
    want = None if topics is None else list({*topics, frame_topic})
    index = 0
    for m in rec.decoded(topics=want):
        latest[m.topic] = m
        new.add(m.topic)
        if m.topic == frame_topic:
            yield Frame(index, m.log_time_ns, m.publish_time_ns, dict(latest), frozenset(new))
            index += 1
            new = set()


@dataclass(frozen=True)
class Divergence:
    """The first place two command streams differ."""

    time_ns: int
    frame: int
    topic: str
    field: str
    expected: Any
    actual: Any

    def __str__(self) -> str:
        return (f"first divergence at frame {self.frame} (t = {self.time_ns} ns) on {self.topic}: "
                f"{self.field} recorded {self.expected!r}, got {self.actual!r}")


def flatten(msg: Any, prefix: str = "") -> dict[str, Any]:
    """``{'header.stamp.sec': 1, 'throttle': 0.5, ...}`` of a rosbags message object."""
    out: dict[str, Any] = {}
    if dataclasses.is_dataclass(msg):
        for f in dataclasses.fields(msg):
            if f.name.startswith("__"):
                continue
            out.update(flatten(getattr(msg, f.name), f"{prefix}{f.name}."))
    elif isinstance(msg, (list, tuple)):
        out[prefix.rstrip(".") + ".len"] = len(msg)
        for i, item in enumerate(msg):
            out.update(flatten(item, f"{prefix}{i}."))
    else:
        out[prefix.rstrip(".")] = msg
    return out


def _equal(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            return bool(np.allclose(a, b, rtol=0.0, atol=tol, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return (math.isnan(fa) and math.isnan(fb)) or abs(fa - fb) <= tol
    return a == b


def diff_messages(expected: Any, actual: Any, tol: float = 1e-6,
                  ignore: Iterable[str] = ()) -> tuple[str, Any, Any] | None:
    """The first differing field (name, expected, actual) of two messages, or None."""
    fe, fa = flatten(expected), flatten(actual)
    skip = tuple(ignore)
    for name in list(fe) + [n for n in fa if n not in fe]:
        if skip and any(name == s or name.startswith(s + ".") for s in skip):
            continue
        if name not in fe or name not in fa:
            return name, fe.get(name, "<absent>"), fa.get(name, "<absent>")
        if not _equal(fe[name], fa[name], tol):
            return name, fe[name], fa[name]
    return None


def diff_commands(expected: Iterable[tuple[int, int, Any]], actual: Iterable[tuple[int, int, Any]],
                  topic: str, *, tol: float = 1e-6, ignore: Iterable[str] = ()) -> Divergence | None:
    """Compare two command streams of (time_ns, frame, message), in order, field by field.

    Returns the first :class:`Divergence` (a stream that ends early diverges at the first
    missing command, field ``<missing>``), or None when they agree to ``tol``.
    """
    ignore = tuple(ignore)
    it_e, it_a = iter(expected), iter(actual)
    end = object()
    while True:
        e, a = next(it_e, end), next(it_a, end)
        if e is end and a is end:
            return None
        if e is end or a is end:
            t, frame, _ = a if e is end else e
            return Divergence(t, frame, topic, "<missing>",
                              "<end of stream>" if e is end else "<command>",
                              "<end of stream>" if a is end else "<command>")
        d = diff_messages(e[2], a[2], tol, ignore)
        if d is not None:
            return Divergence(e[0], e[1], topic, *d)
