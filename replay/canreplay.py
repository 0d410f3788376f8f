"""CAN replay: recorded can_msgs/msg/Frame traffic fed to a fresh bridge core reproduces the
bridge's decoded outputs (``icoil resim --can``).

A bridge run with ``--publish-frames`` records every frame it received on ``<ns>/can/rx``,
stamped (wall-clock ns) when the bridge core got it. :func:`replay_can` feeds those frames, in
order, into a fresh :class:`vehicle_bridge.bridge.BridgeCore` with their stamps as the core's
clock (and the ``<ns>/initialpose`` resets at their receive times), then rebuilds each recorded
``<ns>/odom`` and ``<ns>/vehicle/status`` message from the replayed core's state with the bridge
node's own publishing code (:class:`vehicle_bridge.node.BridgeNode`) and diffs them field by
field (:func:`replay.diff.diff_messages`).

Which frames a published message had seen: the bridge stamps a message, then reads the
core's state under the runner's lock, so the state holds about the frames stamped before the
message. It can be off: a frame the runner took in between (up to ``lookahead_frames`` more),
or, with bus-time stamps, frames sent before the stamp that the runner had not taken yet (a
late wake-up: up to ``max_lag_s`` of frames fewer). Those states are tried too, nearest
first; a message matched that way counts as ``raced``.

What only CAN cannot give: ``VehicleStatus.enabled`` (the car's ENABLED *and* the bridge's
gate, which commands and the operator drive) is not compared by default. The integrated pose
is exact when the frames carry the core's own clock (:mod:`replay.cantap`); the stock
``TappedBridgeCore`` stamps a frame when it was received, while the core integrates on the
frame's bus time, so there the pose matches only to the receive jitter (``pose_tol_m``,
about 1e-3 m; speeds, steering, yaw rate and the status match exactly).
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass, field
from typing import Any

from keyspace import msgs, topics
from keyspace.types import deserialize, serialize

from .diff import Divergence, diff_messages
from .errors import ReplayError
from .reader import Recording

log = logging.getLogger(__name__)

POSE_FIELDS = ("pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.z",
               "pose.pose.orientation.w")


class NoCanFramesError(ReplayError, ValueError):
    """The recording has no ``<ns>/can/rx`` frames (record a bridge run with --publish-frames)."""


@dataclass(frozen=True, kw_only=True)
class CanReplayConfig:
    """What to replay and how to compare: ``tol`` per field, ``pose_tol_m`` for the integrated
    pose (m, and the quaternion's z/w; None: ``tol``), ``ignore`` extra fields."""

    namespace: str = topics.CAR_NS
    bridge: Any = None                       # vehicle_bridge BridgeConfig (None: the default)
    tol: float = 1e-6
    pose_tol_m: float | None = None
    ignore: tuple[str, ...] = ()
    status_ignore: tuple[str, ...] = ("enabled",)
    lookahead_frames: int = 2
    max_lag_s: float = 0.1


@dataclass
class CanReplayResult:
    recording: str
    namespace: str
    rx_frames: int = 0
    initial_poses: int = 0
    compared: dict = field(default_factory=dict)    # topic -> messages compared
    mismatches: dict = field(default_factory=dict)  # topic -> messages that differ
    raced: int = 0
    first: Divergence | None = None
    max_pose_error_m: float = 0.0
    diagnostics: dict = field(default_factory=dict)  # the replayed core's counters

    @property
    def diverged(self) -> bool:
        return self.first is not None

    def to_dict(self) -> dict:
        first = None
        if self.first is not None:
            d = self.first
            first = {"frame": d.frame, "stamp_ns": d.time_ns, "topic": d.topic, "field": d.field,
                     "expected": _plain(d.expected), "actual": _plain(d.actual)}
        return {"recording": self.recording, "namespace": self.namespace, "rx_frames": self.rx_frames,
                "initial_poses": self.initial_poses, "compared": self.compared,
                "mismatches": self.mismatches, "raced": self.raced,
                "max_pose_error_m": self.max_pose_error_m, "first_divergence": first,
                "diagnostics": self.diagnostics}

    def summary(self) -> str:
        counts = ", ".join(f"{t} {n} ({self.mismatches.get(t, 0)} differ)" for t, n in self.compared.items())
        head = f"CAN replay of {self.rx_frames} frames: {counts}; max pose error {self.max_pose_error_m:.2e} m"
        return f"{head}\n{self.first}" if self.first else f"{head}: reproduced"


def _plain(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool)) or v is None else repr(v)


class _Capture:
    """Stands in for a BridgeNode's publishers so its own code builds the messages."""

    def __init__(self, namespace: str):
        prefix = namespace.strip("/").replace("/", "_")
        self.odom_frame = f"{prefix}/odom" if prefix else "odom"
        self.base_frame = f"{prefix}/base_link" if prefix else "base_link"
        self.got: list = []
        self.p_odom = self.p_tf = self.p_status = self

    def publish(self, msg: Any, source_time_ns: int | None = None) -> None:
        self.got.append(msg)

    def build(self, kind: str, state: Any, stamp: int) -> Any:
        from vehicle_bridge.node import BridgeNode

        self.got.clear()
        getattr(BridgeNode, f"_publish_{kind}")(self, state, stamp)
        return self.got[0]


def replay_can(rec: Recording, cfg: CanReplayConfig = CanReplayConfig()) -> CanReplayResult:
    """Replay ``<ns>/can/rx`` into a fresh BridgeCore; diff ``<ns>/odom`` and ``<ns>/vehicle/status``."""
    from vehicle_bridge.bridge import BridgeConfig, BridgeCore
    from keyspace.topics import INITIAL_POSE

    ns = cfg.namespace
    rx_t, odom_t = topics.CAN_RX.resolve(ns), topics.ODOM.resolve(ns)
    status_t, pose_t = topics.VEHICLE_STATUS.resolve(ns), INITIAL_POSE.resolve(ns)
    frames, poses, outputs = [], [], []
    for m in rec.decoded(topics=[rx_t, odom_t, status_t, pose_t]):
        if m.topic == rx_t:
            if not (m.msg.is_error or m.msg.is_rtr):
                frames.append((msgs.stamp_ns(m.msg.header), m.sequence, int(m.msg.id),
                               bytes(m.msg.data[:m.msg.dlc])))
        elif m.topic == pose_t:
            p = m.msg.pose.pose
            poses.append((m.log_time_ns, p.position.x, p.position.y, msgs.yaw_from_quaternion(p.orientation)))
        else:
            outputs.append((msgs.stamp_ns(m.msg.header), m.topic, m.typename, m.msg))
    if not frames:
        raise NoCanFramesError(f"{rec.path}: no frames on {rx_t} (record a bridge run with --publish-frames)")
    frames.sort(key=lambda f: (f[0], f[1]))
    result = CanReplayResult(str(rec.path), ns, rx_frames=len(frames), initial_poses=len(poses))

    # the core's state after each prefix of the frames (states[k]: after the first k)
    core = BridgeCore(cfg.bridge or BridgeConfig())
    events = sorted([(f[0], 1, f) for f in frames] + [(p[0], 0, p) for p in poses], key=lambda e: (e[0], e[1]))
    stamps, states = [], [core.vehicle_state()]
    for _, kind, ev in events:
        if kind == 0:
            core.odometry.reset(*ev[1:])
            states[-1] = core.vehicle_state()
            continue
        core.on_can_frame(ev[0], ev[2], ev[3])
        stamps.append(ev[0])
        states.append(core.vehicle_state())
    result.diagnostics = core.diagnostics()

    cap = _Capture(ns)
    for i, (stamp, topic, typename, recorded) in enumerate(sorted(outputs, key=lambda o: o[0])):
        kind = "odom" if topic == odom_t else "status"
        ignore = cfg.ignore + (cfg.status_ignore if kind == "status" else POSE_FIELDS)
        k = bisect.bisect_right(stamps, stamp)
        first_diff = None
        lo = bisect.bisect_left(stamps, stamp - int(cfg.max_lag_s * 1e9))
        near = sorted(range(lo, min(k + cfg.lookahead_frames, len(states) - 1) + 1), key=lambda j: abs(j - k))
        for j in near:
            actual = deserialize(serialize(cap.build(kind, states[j], stamp)), typename)
            d = diff_messages(recorded, actual, cfg.tol, ignore)
            if d is None and kind == "odom":
                d = diff_messages(recorded, actual, cfg.tol if cfg.pose_tol_m is None else cfg.pose_tol_m,
                                  cfg.ignore)
            if d is None:
                if kind == "odom":
                    err = abs(complex(recorded.pose.pose.position.x - actual.pose.pose.position.x,
                                      recorded.pose.pose.position.y - actual.pose.pose.position.y))
                    result.max_pose_error_m = max(result.max_pose_error_m, err)
                result.raced += j != k
                break
            first_diff = first_diff or d
        else:
            result.mismatches[topic] = result.mismatches.get(topic, 0) + 1
            if result.first is None:
                result.first = Divergence(stamp, i, topic, *first_diff)
                log.info("%s", result.first)
        result.compared[topic] = result.compared.get(topic, 0) + 1
    return result
