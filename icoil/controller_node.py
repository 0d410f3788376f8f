"""The controller on the key space: one loop for every mode (CO, IL, iCOIL).

It sees only topics under a vehicle namespace (``/twin`` or ``/car``): odometry, boxes
(ground truth or perception: the flag picks the topic, nothing else), the parking task and,
for IL, the BEV image. Each new odometry stamp is a frame; the node gathers that frame's
inputs, asks its :class:`Policy` for a command, and publishes the command stamped with the
frame it answers, plus a status.

Frame assembly: boxes (and the BEV) stamped like the odometry are waited for up to
``inputs_wait_s`` when they run on the same clock (stamps within ``same_clock_s``); from
another clock (the car's bridge stamps odometry by wall time, the twin its boxes by sim
time) the newest ones are used. Bad input never ends the loop: it is counted, reported on
/diagnostics, and the car brakes when a frame cannot be trusted.
"""

from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from keyspace import msgs, topics
from keyspace.keys import SENSOR_QOS
from keyspace.node import Node
from keyspace.ratelimit import RateLimitedLog

from icoil.co.lowlevel import BRAKE, Command
from icoil.inputs import BoxVelocityEstimator, parking_task

log = logging.getLogger(__name__)


@dataclass
class Frame:
    """One frame's inputs, in the odom frame: ``ego`` = (x, y, yaw, v, delta or None)."""

    stamp_ns: int
    ego: tuple
    boxes: list
    task: Any
    bev: Any = None  # sensor_msgs/Image or None
    boxes_fresh: bool = True
    # the compute latency expected before this frame's command goes out (ns; the node's recent
    # measurement): CO predicts the state that far ahead, where the command will act
    latency_ns: int = 0


@dataclass
class Decision:
    """A policy's answer: the command and what the status message reports."""

    command: Command
    mode: int  # icoil_msgs/ControllerStatus MODE_*
    detail: str = ""
    il_time_s: float = 0.0
    co_time_s: float = 0.0
    uncertainty: float = 0.0
    complexity: float = 0.0
    ratio: float = 0.0
    lambda_threshold: float = 0.0
    guard_frames_left: int = 0
    entropy: float = 0.0
    path: Any = None  # (N, >=3) array of x, y, yaw when (re)planned
    extra: dict = field(default_factory=dict)


@dataclass
class EpisodeStats:
    """Per-episode counts of the controller's decisions: mode share and compute times."""

    frames: int = 0
    mode_frames: dict = field(default_factory=dict)  # mode -> frames
    il_times_s: list = field(default_factory=list)
    co_times_s: list = field(default_factory=list)
    late_frames: int = 0  # answered by the deadline brake

    def add(self, d: "Decision", late: bool = False) -> None:
        self.frames += 1
        self.late_frames += int(late)
        self.mode_frames[d.mode] = self.mode_frames.get(d.mode, 0) + 1
        if d.il_time_s > 0:
            self.il_times_s.append(d.il_time_s)
        if d.co_time_s > 0:
            self.co_times_s.append(d.co_time_s)

    def to_dict(self) -> dict:
        n = max(1, self.frames)
        mean = lambda v: sum(v) / len(v) if v else None  # noqa: E731
        median = lambda v: statistics.median(v) if v else None  # noqa: E731
        il, co = median(self.il_times_s), median(self.co_times_s)
        # the rates are 1 / the median step (p50): one slow frame does not set an episode's figure
        return {"frames": self.frames, "mode_share": {"il": self.mode_frames.get(0, 0) / n,
                                                       "co": self.mode_frames.get(1, 0) / n},
                "il_hz": 1.0 / il if il else None, "co_hz": 1.0 / co if co else None,
                "il_p50_s": il, "co_p50_s": co,
                "il_mean_s": mean(self.il_times_s), "co_mean_s": mean(self.co_times_s),
                "late_frames": self.late_frames}


class Policy(Protocol):
    needs_bev: bool

    def reset(self) -> None: ...

    def decide(self, frame: Frame) -> Decision: ...


@dataclass(frozen=True, kw_only=True)
class ControllerNodeConfig:
    namespace: str = topics.TWIN_NS
    boxes: str = "ground-truth"  # "ground-truth" | "perception"
    inputs_wait_s: float = 2.0
    same_clock_s: float = 1.0
    odom_timeout_s: float = 0.5
    # measure the time from a frame's odometry to its command and tell the policy (CO predicts
    # the state over it): a loaded host's slow answers act later, and the car moves meanwhile.
    # On by default since session 11: under load it parked the layout that collided otherwise
    # (docs/co.md "Compute latency"); icoil drive --no-latency-compensation
    compensate_latency: bool = True
    max_latency_s: float = 0.5  # the estimate is capped here
    # A frame's command is due this long (wall s) after its odometry arrived. A decision still
    # running then (on a loaded host a failing CO solve took 170-290 ms beside a parked car, and
    # the car drove on under the old command until it hit: bench seed 1207) is answered with a
    # brake at once, steering held; its own command, computed from a state that old, is not sent
    # (its status is, detail "late: ..."). None: no deadline (docs/co.md "Answer deadline").
    answer_deadline_s: float | None = 0.2


class AnswerDeadline:
    """The frames' answer deadlines, watched on a thread of its own.

    ``arrived(stamp, ...)`` (the odometry callback) starts a frame's clock; a frame still open
    ``deadline_s`` later is answered by ``fire(stamp)`` (the node's brake) on this thread. The
    controller loop calls ``begin(stamp)`` when it picks a frame (False: the deadline answered it
    already) and ``finish(stamp, publish)`` when its decision is ready: ``publish()`` runs (under
    the lock, so no brake goes out in between) unless the deadline answered this frame or a
    newer one already, and the result says whether it ran. ``finish`` closes the frame and every
    frame that arrived before it: a newer answer supersedes them (the car keeps the newest
    command), so a frame the loop never picked, busy with another, is braked only while nothing
    newer has been answered. ``drain()`` -> the brakes sent since the last drain,
    [(stamp, command, sent time_ns, arrived time_ns)].
    """

    def __init__(self, deadline_s: float, fire: Callable[[int], Command]):
        self.deadline_s = float(deadline_s)
        self._fire = fire
        self._cond = threading.Condition()
        self._seq = 0
        self._open: OrderedDict[int, tuple[float, int, int]] = OrderedDict()  # stamp -> (due, arrived ns, seq)
        self._fired: OrderedDict[int, int] = OrderedDict()  # stamp -> seq, the last 256
        self._last_fired_seq = 0
        self._closed_stamp: int | None = None  # the last frame finished
        self._sent: list[tuple[int, Command, int, int]] = []
        self._closed = False
        self._thread = threading.Thread(target=self._loop, daemon=True, name="answer-deadline")
        self._thread.start()

    def arrived(self, stamp: int, arrived_ns: int | None = None, age_s: float = 0.0) -> None:
        """Frame ``stamp``'s odometry arrived (at wall time ``arrived_ns``, ``age_s`` ago)."""
        with self._cond:
            order = frame_order(self._closed_stamp, stamp)
            if order == "reset":
                # a new episode: its stamps start again from 0, the last one's are no answers to them
                self._open.clear()
                self._fired.clear()   # (its brakes not drained yet stay: the loop settles them first)
                self._closed_stamp = None
            elif order == "old" or stamp in self._open or stamp in self._fired:
                return  # (a repeat, or older than a frame answered already: the loop skips it too)
            self._seq += 1
            self._open[stamp] = (time.monotonic() + self.deadline_s - age_s,
                                 time.time_ns() if arrived_ns is None else int(arrived_ns), self._seq)
            self._cond.notify()

    def begin(self, stamp: int, arrived_ns: int | None = None, age_s: float = 0.0) -> bool:
        self.arrived(stamp, arrived_ns, age_s)  # (the loop may see the message before the callback ran)
        with self._cond:
            return stamp not in self._fired

    def finish(self, stamp: int, publish: Callable[[], Any] | None = None) -> bool:
        with self._cond:
            seq = self._open[stamp][2] if stamp in self._open else self._fired.get(stamp, 0)
            ok = seq == 0 or self._last_fired_seq < seq  # (a braked frame's seq is <= the last braked)
            if ok and publish is not None:
                publish()
            if stamp in self._open:
                while self._open:
                    if self._open.popitem(last=False)[0] == stamp:
                        break
            self._closed_stamp = stamp
            return ok

    def drain(self) -> list[tuple[int, Command, int, int]]:
        with self._cond:
            out, self._sent = self._sent, []
            return out

    def _loop(self) -> None:
        with self._cond:
            while not self._closed:
                if not self._open:
                    self._cond.wait()
                    continue
                stamp, (due, arrived_ns, seq) = next(iter(self._open.items()))
                left = due - time.monotonic()
                if left > 0:
                    self._cond.wait(left)
                    continue
                del self._open[stamp]
                self._fired[stamp], self._last_fired_seq = seq, seq
                while len(self._fired) > 256:
                    self._fired.popitem(last=False)
                try:  # under the lock: no newer answer goes out before this brake
                    cmd = self._fire(stamp)
                except Exception as exc:  # (the publisher closing at shutdown)
                    log.error("answer deadline: the brake for %d was not sent: %s", stamp, exc)
                    continue
                self._sent.append((stamp, cmd, time.time_ns(), arrived_ns))

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()


#: The status detail's prefix on a frame answered by the deadline brake (resim reads it); on a
#: frame braked before the loop decided it at all, the whole detail is NOT_DECIDED.
LATE = "late: "
NOT_DECIDED = LATE + "not decided (the controller was busy)"
#: The detail of a frame braked because no parking task had arrived (resim reads it too: the
#: task and the odometry come on different subscriptions, so the node's order can differ from
#: the recording's log order).
NO_TASK = "no parking task"


def deadline_brake(last: Command | None) -> Command:
    """The command sent when a frame's answer is late: full brake, the last command's steering
    and gear held (turning the wheels back while braking moves the car off its path)."""
    if last is None:
        return BRAKE
    return Command(throttle=0.0, steer=last.steer, brake=1.0, reverse=last.reverse)


class LatencyEstimate:
    """The compute latency a frame is expected to take, from what it has taken so far (the
    wait for its boxes: known when the policy starts) plus the policy's decision time, the
    median of the last ``window`` measured (one stall, such as an episode's first frame while
    the solvers warm up, does not move it; none until three are in); capped at ``cap_ns``."""

    def __init__(self, window: int = 5, cap_ns: int = 500_000_000):
        self._recent: deque[int] = deque(maxlen=window)
        self.cap_ns = cap_ns

    def add(self, decide_ns: int) -> None:
        """One frame's decision time (policy start to command out), ns."""
        self._recent.append(max(0, int(decide_ns)))

    def expected_ns(self, elapsed_ns: int = 0) -> int:
        """The latency of a frame whose policy starts ``elapsed_ns`` after its odometry arrived."""
        r = sorted(self._recent)
        decide = r[len(r) // 2] if len(r) >= 3 else 0
        return min(self.cap_ns, max(0, int(elapsed_ns)) + decide)


#: How many messages by stamp the node keeps per input (boxes, BEV); resim keeps the same.
BOXES_KEEP = 20
BEV_KEEP = 5


def frame_order(last_stamp: int | None, stamp: int) -> str:
    """How the node treats an odometry stamp after ``last_stamp`` (ns): "new" (a frame),
    "old" (a repeat or out of order: skipped) or "reset" (more than 1 s back: a new episode)."""
    if last_stamp is not None and stamp < last_stamp - int(1e9):
        return "reset"
    if last_stamp is not None and stamp <= last_stamp:
        return "old"
    return "new"


def assemble_frame(odom, task, boxes_msg, exact: bool, bev, estimator: BoxVelocityEstimator):
    """The pure part of a frame: nav_msgs/Odometry, the converted task (or None), the chosen
    boxes message (or None) and whether its stamp matched, the BEV (or None) -> the
    :class:`Frame` for the policy, or the braking :class:`Decision` the node sends instead.
    ``estimator`` is updated with the boxes. ``icoil resim`` rebuilds frames with this too."""
    stamp = msgs.stamp_ns(odom.header)
    if task is None:
        return Decision(command=BRAKE, mode=2, detail=NO_TASK)
    if boxes_msg is None:
        return Decision(command=BRAKE, mode=2, detail="no boxes yet")
    x, y, yaw, v, _ = msgs.odometry_state(odom)
    boxes = estimator.update(boxes_msg, ego_xy=(x, y))
    return Frame(stamp_ns=stamp, ego=(x, y, yaw, v, None), boxes=boxes, task=task, bev=bev,
                 boxes_fresh=exact)


class TaskInput:
    """The parking task message -> the CO task, converted once per message; a bad one is
    counted and the previous task kept."""

    def __init__(self):
        self.msg = None
        self.task = None
        self.task_stamp_ns = 0  # the header stamp of the message ``task`` came from
        self.bad = 0

    def update(self, msg):
        if msg is not None and msg is not self.msg:
            self.msg = msg
            try:
                self.task = parking_task(msg)
                self.task_stamp_ns = msgs.stamp_ns(msg.header)
            except ValueError as exc:
                self.bad += 1
                raise ValueError(f"bad parking task ignored: {exc}") from exc
        return self.task

    def new_episode(self, msg, stamp_ns: int):
        """A new episode's first frame (stamped ``stamp_ns``) after the stamps went back: the
        task, if its message (the newest, ``msg``, or the last good one when ``msg`` is bad) is
        stamped more than 1 s after the frame, is the last episode's and counts no longer; the
        next message is taken as usual. (Only at a reset, so a clock difference between the
        task's sender and the odometry's never hides a task.)"""
        try:
            self.update(msg)
        finally:
            if self.task is not None and self.task_stamp_ns > stamp_ns + int(1e9):
                self.task = None
        return self.task


class StampBuffer:
    """The last few messages of a topic, by header stamp."""

    def __init__(self, keep: int = BOXES_KEEP):
        self.keep = keep
        self._items: OrderedDict[int, Any] = OrderedDict()
        self._cond = threading.Condition()

    def add(self, msg, info) -> None:
        with self._cond:
            self._items[msgs.stamp_ns(msg.header)] = msg
            while len(self._items) > self.keep:
                self._items.popitem(last=False)
            self._cond.notify_all()

    def drop_after(self, stamp: int) -> int:
        """Forget messages stamped after ``stamp`` (at a new episode: the old one's); returns how many."""
        with self._cond:
            old = [s for s in self._items if s > stamp]
            for s in old:
                del self._items[s]
            return len(old)

    def latest(self):
        with self._cond:
            return next(reversed(self._items.items())) if self._items else None

    def pick(self, stamp: int, same_clock_s: float):
        """(msg, exact, final) for ``stamp`` now: the message stamped ``stamp`` (exact), else
        the newest; final = False when it is worth waiting (same clock, nothing newer yet)."""
        with self._cond:
            if stamp in self._items:
                return self._items[stamp], True, True
            last = next(reversed(self._items)) if self._items else None
            same_clock = last is not None and abs(last - stamp) <= same_clock_s * 1e9
            final = last is not None and (not same_clock or last > stamp)
            return (self._items[last] if last is not None else None), False, final

    def get(self, stamp: int, wait_s: float, same_clock_s: float):
        """(msg, exact) for ``stamp``: waits for it when the stream runs on the same clock."""
        deadline = time.monotonic() + wait_s
        with self._cond:
            while True:
                msg, exact, final = self.pick(stamp, same_clock_s)
                if final or time.monotonic() >= deadline:
                    return msg, exact
                self._cond.wait(min(0.02, max(0.0, deadline - time.monotonic())))


class ControllerNode:
    """Runs a :class:`Policy` on a :class:`Node`; ``run()`` until ``stop()``."""

    def __init__(self, node: Node, policy: Policy, config: ControllerNodeConfig | None = None):
        self.node, self.policy = node, policy
        self.config = cfg = config or ControllerNodeConfig()
        ns = cfg.namespace
        box_spec = topics.GT_DETECTIONS if cfg.boxes == "ground-truth" else topics.DETECTIONS
        if cfg.boxes not in ("ground-truth", "perception"):
            raise ValueError(f"boxes must be ground-truth or perception, not {cfg.boxes!r}")
        self.boxes_by_stamp = StampBuffer(keep=BOXES_KEEP)
        self.bev_by_stamp = StampBuffer(keep=BEV_KEEP)
        self.estimator = BoxVelocityEstimator()
        self._last_command: Command | None = None
        self.late_answers = 0  # frames braked at the answer deadline
        self._deadline = (AnswerDeadline(cfg.answer_deadline_s, self._deadline_brake)
                          if cfg.answer_deadline_s is not None else None)
        self.s_odom = node.create_subscription(topics.ODOM.resolve(ns), topics.ODOM.typename,
                                               self._odom_arrived if self._deadline is not None else None)
        self.s_boxes = node.create_subscription(box_spec.resolve(ns), box_spec.typename, self.boxes_by_stamp.add)
        self.s_task = node.create_subscription(topics.PARKING_TASK.resolve(ns), topics.PARKING_TASK.typename)
        self.s_bev = (node.create_subscription(topics.BEV_IMAGE.resolve(ns), topics.BEV_IMAGE.typename,
                                               self.bev_by_stamp.add, qos=SENSOR_QOS)
                      if policy.needs_bev else None)
        if hasattr(policy, "attach"):  # policies with outputs of their own (IL's probabilities)
            policy.attach(node, ns)
        self.p_cmd = node.create_publisher(topics.CONTROL_CMD.resolve(ns), topics.CONTROL_CMD.typename)
        self.p_status = node.create_publisher(topics.ICOIL_STATUS.resolve(ns), topics.ICOIL_STATUS.typename)
        self.p_path = node.create_publisher(topics.PLAN.resolve(ns), topics.PLAN.typename)
        self.p_diag = node.create_publisher(topics.DIAGNOSTICS.resolve(ns), topics.DIAGNOSTICS.typename)
        self._stop = threading.Event()
        self._prefix = ns.strip("/").replace("/", "_")
        self.frames = 0
        self.stale_inputs = 0
        self.no_task_frames = 0
        self.errors = 0
        self._last_stamp: int | None = None
        self._task_input = TaskInput()
        self._warn = RateLimitedLog(log, 2.0)
        self.decisions: list[tuple[int, Decision]] = []  # kept small; for tests and summaries
        self.keep_decisions = 0
        self.episodes: list[EpisodeStats] = []
        self._episode = EpisodeStats()
        self.latency = LatencyEstimate(cap_ns=int(cfg.max_latency_s * 1e9))

    @property
    def task(self):
        """The parking task the controller works to (icoil.co ParkingTask, its goal where it aims), or None."""
        return self._task_input.task

    def stop(self) -> None:
        self._stop.set()
        if self._deadline is not None:
            self._deadline.close()

    def _odom_arrived(self, msg, info) -> None:
        """(Zenoh thread) a frame's clock starts when its odometry arrives."""
        self._deadline.arrived(msgs.stamp_ns(msg.header), info.receive_time_ns)

    def _deadline_brake(self, stamp: int) -> Command:
        """(The deadline's thread) the brake for a frame not answered in time."""
        self.late_answers += 1
        return self._publish_command(stamp, deadline_brake(self._last_command))

    def _settle_late(self, deciding: int | None = None):
        """The brakes the deadline sent: CO is told what the car got, in stamp order (its record of
        the commands in flight keeps only newer stamps), and each frame the loop did not decide
        gets its status (``NOT_DECIDED``). Returns (brake, latency) of ``deciding``, if braked."""
        mine = None
        drained = self._deadline.drain() if self._deadline is not None else []
        for stamp, cmd, at, arrived in drained:
            took = max(1, at - arrived)
            self._tell_sent(stamp, cmd, took)
            if stamp == deciding:
                mine = (cmd, took)
                continue
            self._publish(stamp, Decision(command=cmd, mode=2, detail=NOT_DECIDED), 0, took, command=False, late=True)
        if drained:
            self._warn.warning("%d frame(s) braked at the answer deadline (%.0f ms) so far: the controller "
                               "is too slow for this host's load", self.late_answers,
                               1e3 * self.config.answer_deadline_s)
        return mine

    def run(self, max_frames: int | None = None) -> None:
        seen = 0
        last_diag = 0.0
        while not self._stop.is_set() and (max_frames is None or self.frames < max_frames):
            got = self.s_odom.wait(0.2, after=seen)
            if got is None:
                continue
            seen = self.s_odom.received
            odom, info = got
            try:
                self._frame(odom, info.receive_time_ns)
            except Exception as exc:  # the loop must survive anything one frame does
                self.errors += 1
                self._warn.error("controller frame failed (%d so far): %s: %s", self.errors,
                                 type(exc).__name__, exc)
                self._publish(msgs.stamp_ns(odom.header), Decision(command=BRAKE, mode=2, detail=f"error: {exc}"))
            if time.monotonic() - last_diag > 1.0:
                last_diag = time.monotonic()
                self._diagnostics(msgs.stamp_ns(odom.header))

    def _frame(self, odom, received_ns: int | None = None) -> None:
        """One frame, from its odometry (received at wall time ``received_ns``, ``time.time_ns``)."""
        cfg = self.config
        stamp = msgs.stamp_ns(odom.header)
        order = frame_order(self._last_stamp, stamp)
        if order == "reset":
            log.info("odometry went back in time: a new episode; resetting the controller")
            self._settle_late()  # the last episode's late frames, told before it closes
            self.end_episode()
            self.policy.reset()
            self.estimator.reset()
            self._last_command = None
            self._current_task(new_episode_at=stamp)
            # the last episode's boxes and BEVs are stamped later than this frame: never use them
            horizon = stamp + int(cfg.same_clock_s * 1e9)
            self.boxes_by_stamp.drop_after(horizon)
            if self.s_bev is not None:
                self.bev_by_stamp.drop_after(horizon)
        elif order == "old":
            return
        self._last_stamp = stamp
        arrived = received_ns if received_ns is not None else time.time_ns()
        dl = self._deadline
        if dl is not None:
            is_open = dl.begin(stamp, arrived, (time.time_ns() - arrived) / 1e9)
            self._settle_late()  # frames braked while the loop was busy before this one
            if not is_open:        # this one too, before the loop got to it: nothing to decide
                dl.finish(stamp)
                return
        try:
            decision, expected, took = self._decide(odom, stamp, arrived, received_ns is not None)
        except BaseException:
            if dl is not None:  # run() answers it with a brake, unless the deadline did
                dl.finish(stamp)
                self._settle_late()
            raise
        sent = dl is None or dl.finish(stamp, lambda: self._publish_command(stamp, decision.command))
        if not sent:
            mine = self._settle_late(deciding=stamp)  # (CO is told what the car really got)
            if mine is None:  # (a newer frame was braked first: not seen so far)
                mine = (deadline_brake(self._last_command), max(1, took))
                self._tell_sent(stamp, *mine)
            decision.command, took = mine  # what the car got
            decision.detail = f"{LATE}{decision.detail}"
        elif took:  # (publishing takes well under a ms)
            self._tell_sent(stamp, decision.command, took)
        self._publish(stamp, decision, expected, took, command=dl is None, late=not sent)
        if decision.path is not None:
            self._publish_path(stamp, decision.path)

    def _decide(self, odom, stamp: int, arrived: int, timed: bool) -> tuple[Decision, int, int]:
        """The frame's inputs gathered and the policy's decision -> (decision, expected latency,
        measured latency ns; both 0 unless the latency is compensated)."""
        cfg = self.config
        task = self._current_task()
        boxes_msg, exact, bev = None, False, None
        if task is None:
            self.no_task_frames += 1
            self._warn.warning("no parking task yet on %s: braking", self.s_task.topic)
        else:
            boxes_msg, exact = self.boxes_by_stamp.get(stamp, cfg.inputs_wait_s, cfg.same_clock_s)
            if self.s_bev is not None:
                bev, bev_exact = self.bev_by_stamp.get(stamp, cfg.inputs_wait_s, cfg.same_clock_s)
                exact = exact and bev_exact
            if boxes_msg is None or not exact:
                self.stale_inputs += 1
        frame = assemble_frame(odom, task, boxes_msg, exact, bev, self.estimator)
        if isinstance(frame, Decision):
            return frame, 0, 0
        measure = cfg.compensate_latency and timed
        started = time.time_ns()
        if measure:
            frame.latency_ns = self.latency.expected_ns(started - arrived)
            if cfg.answer_deadline_s is not None:  # it is answered by then, one way or the other
                frame.latency_ns = min(frame.latency_ns, int(cfg.answer_deadline_s * 1e9))
        decision = self.policy.decide(frame)
        self.frames += 1
        if not measure:
            return decision, 0, 0
        done = time.time_ns()
        self.latency.add(done - started)
        return decision, frame.latency_ns, max(1, done - arrived)

    @property
    def bad_task(self) -> int:
        return self._task_input.bad

    def end_episode(self) -> None:
        """Close the current episode's statistics (at a reset, and when the node stops)."""
        if self._episode.frames:
            self.episodes.append(self._episode)
        self._episode = EpisodeStats()

    def _current_task(self, new_episode_at: int | None = None):
        """The task for this frame from the newest task message; at a new episode's first frame
        (``new_episode_at``, its stamp) the last episode's task is dropped (``TaskInput.new_episode``)."""
        got = self.s_task.latest()
        msg = got[0] if got is not None else None
        try:
            if new_episode_at is not None:
                return self._task_input.new_episode(msg, new_episode_at)
            return self._task_input.update(msg)
        except ValueError as exc:
            self._warn.warning("%s", exc)
            return self._task_input.task

    def _tell_sent(self, stamp: int, command: Command, took_ns: int) -> None:
        """Tell the policy what the car got for frame ``stamp``, ``took_ns`` after its odometry."""
        if hasattr(self.policy, "command_sent"):
            self.policy.command_sent(stamp, command, took_ns)

    def _publish_command(self, stamp: int, c: Command) -> Command:
        self.p_cmd.publish(msgs.vehicle_control(stamp, throttle=c.throttle, steer=c.steer, brake=c.brake,
                                                reverse=c.reverse, hand_brake=c.hand_brake), stamp)
        self._last_command = c
        return c

    def _publish(self, stamp: int, d: Decision, expected_latency_ns: int = 0, latency_ns: int = 0,
                 command: bool = True, late: bool = False) -> None:
        """The decision's command (unless it went out already) and its status."""
        if command:
            self._publish_command(stamp, d.command)
        CS = msgs.T("icoil_msgs/msg/ControllerStatus")
        f = lambda v: float(v) if v is not None and math.isfinite(v) else 0.0  # noqa: E731
        self.p_status.publish(CS(
            header=msgs.header(stamp), mode=d.mode, uncertainty=f(d.uncertainty), complexity=f(d.complexity),
            ratio=f(d.ratio), lambda_threshold=f(d.lambda_threshold), guard_frames_left=int(d.guard_frames_left),
            entropy=f(d.entropy), il_solve_time_s=f(d.il_time_s), co_solve_time_s=f(d.co_time_s),
            frame_stamp_ns=stamp, expected_latency_ns=int(expected_latency_ns), latency_ns=int(latency_ns),
            detail=d.detail), stamp)
        self._episode.add(d, late=late)
        if self.keep_decisions:
            self.decisions.append((stamp, d))
            del self.decisions[:-self.keep_decisions]

    def _publish_path(self, stamp: int, path) -> None:
        frame_id = f"{self._prefix}/odom" if self._prefix else "odom"
        PS = msgs.T("geometry_msgs/msg/PoseStamped")
        poses = [PS(header=msgs.header(stamp, frame_id), pose=msgs.pose(p[0], p[1], p[2])) for p in path]
        self.p_path.publish(msgs.T("nav_msgs/msg/Path")(header=msgs.header(stamp, frame_id), poses=poses), stamp)

    def _diagnostics(self, stamp: int) -> None:
        values = {"frames": self.frames, "stale_inputs": self.stale_inputs, "invalid_boxes": self.estimator.invalid,
                  "bad_task": self.bad_task, "no_task_frames": self.no_task_frames, "errors": self.errors,
                  "malformed_odom": self.s_odom.malformed, "malformed_boxes": self.s_boxes.malformed,
                  "late_answers": self.late_answers}
        policy_counts = self.policy.counters() if hasattr(self.policy, "counters") else {}
        values.update(policy_counts)
        level = 0 if not (self.errors or self.estimator.invalid or self.bad_task
                          or policy_counts.get("solver_timeouts")) else 1
        self.p_diag.publish(msgs.diagnostic_array(stamp, [(level, f"{self.node.name}: inputs", "controller inputs",
                                                           "icoil", values)]), stamp)
