"""Re-simulation: the controller on a recording's inputs, its commands diffed with the recorded ones.

The frames are rebuilt as :class:`icoil.controller_node.ControllerNode` builds them, from the
node's own pieces (``frame_order``, ``TaskInput``, ``StampBuffer.pick``, ``assemble_frame``,
``BoxVelocityEstimator``), so resim and the node cannot drift apart:

* a frame is an ``<ns>/odom`` message whose stamp the recording has a command for (the node
  answers every frame it processes with one command stamped like it; an odometry message it
  skipped, busy with the previous frame, has none);
* the parking task is the newest ``<ns>/parking/task`` received before the frame, except where
  the recorded status says the node had none yet (``NO_TASK``): the task and the odometry reach
  the node on different subscriptions, and under load the task's can come after the first
  frame's odometry although the recorder logged it before;
* the boxes (and for IL the BEV) are picked by stamp from what had arrived, with the node's
  wait: up to ``inputs_wait_s`` after the odometry for the message stamped like it when the
  stream runs on the same clock, else the newest (log times stand in for the node's receive
  times: exact in lockstep, where the stamps match; close in real time);
* the policy runs in lockstep over the frames in order, with the node's reset rule; a frame
  the node answered late (status detail ``late: ...``: the brake it sent at its answer
  deadline, ``ControllerNodeConfig.answer_deadline_s``) is answered with that brake again, so
  the policy's record of what the car got stays the live one's; one braked before the node
  decided it at all (``NOT_DECIDED``) is not decided here either.

Each command is round-tripped through CDR (float32 on the wire) and compared field by field
with the recorded one (:func:`replay.diff.diff_messages`). All times are integer ns: a
frame's ``stamp_ns`` is its odometry header stamp (sim time in the twin, wall time on the car).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from keyspace import msgs, topics
from keyspace.types import deserialize, serialize

from icoil.co.lowlevel import BRAKE
from icoil.controller_node import (BEV_KEEP, BOXES_KEEP, LATE, NO_TASK, NOT_DECIDED, Decision, StampBuffer,
                                   TaskInput, assemble_frame, deadline_brake, frame_order)
from icoil.inputs import BoxVelocityEstimator

from .diff import Divergence, diff_messages
from .errors import ReplayError
from .reader import Recording

log = logging.getLogger(__name__)

CMD_TYPE = topics.CONTROL_CMD.typename


class NothingToCompareError(ReplayError, ValueError):
    """The recording has no commands (or no odometry) of the namespace to re-simulate."""


@dataclass(frozen=True, kw_only=True)
class ResimConfig:
    """What to rebuild and how to compare; times in s, ``tol`` absolute per field."""

    namespace: str = topics.TWIN_NS
    boxes: str = "ground-truth"          # "ground-truth" | "perception", as icoil drive --boxes
    tol: float = 1e-6
    ignore: tuple[str, ...] = ()         # fields not compared, e.g. ("header",)
    inputs_wait_s: float = 2.0           # as icoil drive --inputs-wait
    same_clock_s: float = 1.0
    stop_at_first: bool = False          # stop after the first divergent frame

    def __post_init__(self) -> None:
        if self.boxes not in ("ground-truth", "perception"):
            raise ValueError(f"boxes must be ground-truth or perception, not {self.boxes!r}")

    def topic(self, spec: topics.TopicSpec) -> str:
        return spec.resolve(self.namespace)

    @property
    def box_topic(self) -> str:
        return self.topic(topics.GT_DETECTIONS if self.boxes == "ground-truth" else topics.DETECTIONS)


@dataclass(frozen=True)
class RecordedFrame:
    """One frame's recorded inputs and the recorded answer."""

    index: int
    stamp_ns: int
    log_time_ns: int            # when the odometry was recorded
    odom: Any
    task_msg: Any
    boxes_msg: Any
    exact: bool                 # boxes (and BEV) stamped like the odometry
    bev: Any
    expected: Any               # the recorded carla_msgs/CarlaEgoVehicleControl
    recorded_detail: str = ""   # the recorded icoil/status detail, if any
    # the recorded status's latencies (ns): what the controller's prediction assumed, and the
    # measured one its command went out after (0, 0: not measured, or an older recording)
    recorded_latency_ns: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class FrameOutcome:
    index: int
    stamp_ns: int
    ego: tuple                  # (x, y, yaw, v) from the odometry, odom frame
    detail: str                 # the re-simulated decision's detail
    recorded_detail: str
    diff: tuple[str, Any, Any] | None


@dataclass
class ResimResult:
    """Frames compared, divergent frames, the first divergence (None: the run is reproduced)."""

    recording: str
    namespace: str
    frames: int = 0
    divergent_frames: int = 0
    first: Divergence | None = None
    first_outcome: FrameOutcome | None = None
    first_stamp_ns: int | None = None
    recorded: list = field(default_factory=list)   # (stamp_ns, index, msg) as recorded
    actual: list = field(default_factory=list)     # (stamp_ns, index, msg) re-simulated
    decisions: list = field(default_factory=list)  # Decision per frame

    @property
    def diverged(self) -> bool:
        return self.first is not None

    def to_dict(self) -> dict:
        out = {"recording": self.recording, "namespace": self.namespace, "frames": self.frames,
               "divergent_frames": self.divergent_frames, "first_divergence": None}
        if self.first is not None:
            d, o = self.first, self.first_outcome
            out["first_divergence"] = {
                "frame": d.frame, "stamp_ns": d.time_ns,
                "t_s": (d.time_ns - self.first_stamp_ns) / 1e9, "topic": d.topic, "field": d.field,
                "expected": _plain(d.expected), "actual": _plain(d.actual),
                "ego": dict(zip(("x_m", "y_m", "yaw_rad", "v_mps"), o.ego)) if o else None,
                "recorded_detail": o.recorded_detail if o else "", "resim_detail": o.detail if o else ""}
        return out

    def summary(self) -> str:
        if self.first is None:
            return f"{self.frames} frames re-simulated: no divergence"
        o = self.first_outcome
        t_s = (self.first.time_ns - self.first_stamp_ns) / 1e9
        return (f"{self.first} [t = {t_s:.3f} s into the run; {self.divergent_frames} of "
                f"{self.frames} frames differ]\n  car at x {o.ego[0]:.3f} m, y {o.ego[1]:.3f} m, "
                f"yaw {o.ego[2]:.3f} rad, v {o.ego[3]:.3f} m/s\n"
                f"  recorded: {o.recorded_detail or '-'}\n  resim:    {o.detail or '-'}")


def _plain(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool)) or v is None else repr(v)


def _wire(msg: Any, typename: str = CMD_TYPE) -> Any:
    """The message as a subscriber decodes it (float32 fields rounded as on the wire)."""
    return deserialize(serialize(msg), typename)


def command_msg(stamp_ns: int, decision: Decision) -> Any:
    """The command the node publishes for a decision (ControllerNode._publish), as decoded."""
    c = decision.command
    return _wire(msgs.vehicle_control(stamp_ns, throttle=c.throttle, steer=c.steer, brake=c.brake,
                                      reverse=c.reverse, hand_brake=c.hand_brake))


def _recorded_answers(rec: Recording, cfg: ResimConfig) -> tuple[dict, dict]:
    """stamp -> first recorded command; stamp -> (recorded status detail, (expected, measured
    latency ns))."""
    cmds: dict[int, Any] = {}
    details: dict[int, tuple[str, tuple[int, int]]] = {}
    cmd_topic, status_topic = cfg.topic(topics.CONTROL_CMD), cfg.topic(topics.ICOIL_STATUS)
    for m in rec.decoded(topics=[cmd_topic, status_topic]):
        if m.topic == cmd_topic:
            cmds.setdefault(msgs.stamp_ns(m.msg.header), m.msg)
        elif m.topic == status_topic:  # (recordings from before the latency fields: 0, 0)
            lat = (int(getattr(m.msg, "expected_latency_ns", 0)), int(getattr(m.msg, "latency_ns", 0)))
            details.setdefault(int(m.msg.frame_stamp_ns), (m.msg.detail, lat))
    return cmds, details


@dataclass
class _Pending:
    odom: Any
    stamp_ns: int
    log_ns: int
    task_msg: Any


def recorded_frames(rec: Recording, cfg: ResimConfig = ResimConfig(),
                    needs_bev: bool = False) -> Iterator[RecordedFrame]:
    """The frames the controller node had, in order (see the module docstring)."""
    cmds, details = _recorded_answers(rec, cfg)
    if not cmds:
        raise NothingToCompareError(f"{rec.path}: no {cfg.topic(topics.CONTROL_CMD)} messages to compare with")
    odom_t, task_t, bev_t = cfg.topic(topics.ODOM), cfg.topic(topics.PARKING_TASK), cfg.topic(topics.BEV_IMAGE)
    want = [odom_t, task_t, cfg.box_topic] + ([bev_t] if needs_bev else [])
    boxes, bev = StampBuffer(keep=BOXES_KEEP), StampBuffer(keep=BEV_KEEP)
    pending: deque[_Pending] = deque()
    seen: set[int] = set()
    task_msg = None
    index = 0
    busy_until = 0  # when the node finished the previous frame (its waits), log-time ns
    wait_ns = int(cfg.inputs_wait_s * 1e9)

    def resolve(now_ns: int | None) -> Iterator[RecordedFrame]:
        """Emit pending frames whose inputs are settled by ``now_ns`` (None: the end)."""
        nonlocal index, busy_until
        while pending:
            p = pending[0]
            start = max(p.log_ns, busy_until)
            b_msg, exact, final = boxes.pick(p.stamp_ns, cfg.same_clock_s)
            v_msg = None
            if needs_bev:
                v_msg, v_exact, v_final = bev.pick(p.stamp_ns, cfg.same_clock_s)
                exact, final = exact and v_exact, final and v_final
            detail, lat = details.get(p.stamp_ns, ("", (0, 0)))
            task_msg = None if detail.removeprefix(LATE) == NO_TASK else p.task_msg
            if task_msg is None:   # no task: the node brakes at once, without waiting
                final = True
            elif not final and now_ns is not None and now_ns <= start + wait_ns:
                return               # the node would still be waiting
            busy_until = max(start, now_ns if now_ns is not None else start) if final else start + wait_ns
            pending.popleft()
            yield RecordedFrame(index, p.stamp_ns, p.log_ns, p.odom, task_msg, b_msg, exact, v_msg,
                                cmds[p.stamp_ns], detail, lat)
            index += 1

    for m in rec.decoded(topics=want):
        yield from resolve(m.log_time_ns)  # deadlines passed before this message arrived
        if m.topic == odom_t:
            stamp = msgs.stamp_ns(m.msg.header)
            if stamp in cmds and stamp not in seen:
                seen.add(stamp)
                pending.append(_Pending(m.msg, stamp, m.log_time_ns, task_msg))
        elif m.topic == task_t:
            task_msg = m.msg
        elif m.topic == cfg.box_topic:
            boxes.add(m.msg, None)
        elif m.topic == bev_t:
            bev.add(m.msg, None)
        yield from resolve(m.log_time_ns)
    yield from resolve(None)


def resim(rec: Recording, policy: Any, cfg: ResimConfig = ResimConfig(),
          progress: Callable[[int], None] | None = None) -> ResimResult:
    """Run ``policy`` (an icoil.controller_node.Policy, fresh) over the recorded frames in
    lockstep and compare each command with the recorded one. ``progress(1)`` per frame."""
    result = ResimResult(str(rec.path), cfg.namespace)
    topic = cfg.topic(topics.CONTROL_CMD)
    estimator = BoxVelocityEstimator()
    task_input = TaskInput()
    last_stamp: int | None = None
    last_command = None  # what the node sent last (a late frame's brake holds its steering)
    policy.reset()
    for f in recorded_frames(rec, cfg, needs_bev=bool(getattr(policy, "needs_bev", False))):
        if result.first_stamp_ns is None:
            result.first_stamp_ns = f.stamp_ns
        order = frame_order(last_stamp, f.stamp_ns)
        last_stamp = f.stamp_ns
        if order == "reset":
            policy.reset()
            estimator.reset()
            last_command = None
        try:
            if order == "reset":
                task = task_input.new_episode(f.task_msg, f.stamp_ns)
            else:
                task = task_input.update(f.task_msg)
        except ValueError:
            task = task_input.task
        if f.task_msg is None:  # the node had none (recorded_frames gives none where its status says so)
            task = None
        try:  # as ControllerNode.run: a failing frame brakes
            expected, took = f.recorded_latency_ns
            if f.recorded_detail == NOT_DECIDED:  # braked at the deadline, never decided (nor its
                decision = Decision(command=deadline_brake(last_command), mode=2, detail=NOT_DECIDED)
            else:                                 # boxes given to the velocity estimator)
                out = assemble_frame(f.odom, task, f.boxes_msg if task is not None else None, f.exact,
                                     f.bev, estimator)
                if isinstance(out, Decision):
                    decision = out
                else:  # the latencies the live controller measured: its prediction, re-made
                    out.latency_ns = expected
                    decision = policy.decide(out)
                if f.recorded_detail.startswith(LATE):  # the live node braked at its deadline
                    decision.command = deadline_brake(last_command)
                    decision.detail = f"{LATE}{decision.detail}"
            if took and hasattr(policy, "command_sent"):  # (the node measured it: it told the policy)
                policy.command_sent(f.stamp_ns, decision.command, took)
        except Exception as exc:
            decision = Decision(command=BRAKE, mode=2, detail=f"error: {exc}")
        last_command = decision.command
        actual = command_msg(f.stamp_ns, decision)
        diff = diff_messages(f.expected, actual, cfg.tol, cfg.ignore)
        result.frames += 1
        result.recorded.append((f.stamp_ns, f.index, f.expected))
        result.actual.append((f.stamp_ns, f.index, actual))
        result.decisions.append(decision)
        if progress is not None:
            progress(1)
        if diff is None:
            continue
        result.divergent_frames += 1
        if result.first is None:
            x, y, yaw, v, _ = msgs.odometry_state(f.odom)
            result.first = Divergence(f.stamp_ns, f.index, topic, *diff)
            result.first_outcome = FrameOutcome(f.index, f.stamp_ns, (x, y, yaw, v), decision.detail,
                                                f.recorded_detail, diff)
            log.info("%s", result.first)
            if cfg.stop_at_first:
                break
    return result


def count_frames(rec: Recording, cfg: ResimConfig = ResimConfig()) -> int:
    """How many commands the recording has on the namespace (for a progress bar)."""
    info = rec.topics().get(cfg.topic(topics.CONTROL_CMD))
    return info.count if info else 0
