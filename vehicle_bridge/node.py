"""The vehicle bridge on the key space (``icoil bridge``).

Commands from ``<ns>/control/cmd`` go through ``BridgeCore``'s safety gate to DRIVE_CMD frames
that the runner's own tick sends (50 Hz); CAN feedback becomes ``<ns>/odom`` (nav_msgs/Odometry
of ``car/base_link`` in ``car/odom``, wheel odometry + steering), ``/tf``, ``<ns>/vehicle/status``,
``<ns>/vehicle/battery`` and ``/diagnostics`` (every counter). Optional raw frames as
can_msgs/msg/Frame on ``<ns>/can/rx`` and ``<ns>/can/tx``.

Engaging: ``<ns>/control/enable`` (std_msgs/Bool) is the explicit enable/disable. With
``auto_enable`` the bridge enables itself on a fresh command from a live controller while the
gate is stopped only for want of timely traffic (NOT_ENABLED, STALE_COMMAND, CAR_DISENGAGED):
never after an e-stop, a fault, NaN, lost liveliness, manual mode or an operator's disable.

Controller liveliness: the rmw_zenoh liveliness tokens of the publishers on
``<ns>/control/cmd``; when the last one goes (the process died or closed its session) the
gate's liveliness goes false and the car stops. Samples whose key is a wildcard are rejected
(DESIGN.md section 10).
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from keyspace import msgs, topics
from keyspace.errors import KeyFormatError
from keyspace.keys import ADMIN_SPACE, EntityKind, parse_token
from keyspace.node import MessageInfo, Node
from keyspace.ratelimit import RateLimitedLog

from .bridge import BridgeConfig, BridgeCore, VehicleState
from .codec import CanFrame
from .runner import BridgeRunner
from .safety import GateState, StopReason
from keyspace.topics import BATTERY, INITIAL_POSE

log = logging.getLogger(__name__)

FAULT_BITS = ("HEARTBEAT_LOST", "CMD_STALE", "CMD_CHECKSUM", "CMD_COUNTER", "ESTOP_PRESSED",
              "LOW_BATTERY", "MANUAL_OVERRIDE", "CMD_OUT_OF_RANGE")
# the stops for want of timely traffic: no command yet, a stale command, the car's own
# command/heartbeat timeout (CAR_DISENGAGED; the car checks its own rules again on the new edge)
AUTO_ENABLE_REASONS = (StopReason.NOT_ENABLED, StopReason.STALE_COMMAND, StopReason.CAR_DISENGAGED)


@dataclass(frozen=True, kw_only=True)
class BridgeNodeConfig:
    """How the bridge runs on the key space; rates in Hz."""

    namespace: str = topics.CAR_NS
    auto_enable: bool = False
    publish_frames: bool = False
    watch_liveliness: bool = True
    odom_rate_hz: float = 50.0
    status_rate_hz: float = 20.0
    battery_rate_hz: float = 2.0
    diagnostics_rate_hz: float = 1.0
    frame_queue: int = 4096
    odom_on_frame: bool = False   # publish odometry as each WHEEL_ODOM arrives (<= odom_rate_hz)

    def __post_init__(self) -> None:
        rates = (self.odom_rate_hz, self.status_rate_hz, self.battery_rate_hz, self.diagnostics_rate_hz)
        if not all(math.isfinite(r) and 0 < r <= 1000 for r in rates):
            raise ValueError(f"rates must lie in (0, 1000] Hz: {self}")


class TappedBridgeCore(BridgeCore):
    """A BridgeCore that also queues the frames it receives and produces (for can/rx, can/tx)."""

    def __init__(self, config: BridgeConfig | None = None, maxlen: int = 4096) -> None:
        super().__init__(config)
        self.rx_tap: collections.deque = collections.deque(maxlen=maxlen)
        self.tx_tap: collections.deque = collections.deque(maxlen=maxlen)

    def on_can_frame(self, now_ns: int, arbitration_id: int, data: bytes) -> None:
        # wall-clock stamp of the core's own ``now_ns`` (the runner's monotonic bus time), so a
        # replay of can/rx feeds the core the same intervals as live
        stamp = time.time_ns() - max(0, time.monotonic_ns() - now_ns)
        self.rx_tap.append((stamp, arbitration_id, bytes(data)))
        super().on_can_frame(now_ns, arbitration_id, data)

    def tick(self, now_ns: int) -> list[CanFrame]:
        frames = super().tick(now_ns)
        stamp = time.time_ns()
        for f in frames:
            self.tx_tap.append((stamp, f.arbitration_id, bytes(f.data)))
        return frames


class PublisherWatch:
    """Counts the live rmw_zenoh publisher tokens on one topic; calls ``on_change(count)``."""

    def __init__(self, session: zenoh.Session, domain_id: int, topic: str,
                 on_change: Callable[[int], None]) -> None:
        self.topic = topic
        self._on_change = on_change
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self.appeared = 0
        self.disappeared = 0
        self._sub = session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{domain_id}/**", self._on_sample, history=True)

    @property
    def count(self) -> int:
        with self._lock:
            return len(self._live)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            ent = parse_token(key)
        except KeyFormatError:
            return
        if ent.kind != EntityKind.PUBLISHER or ent.topic != self.topic:
            return
        with self._lock:
            before = len(self._live)
            if sample.kind == zenoh.SampleKind.DELETE:
                self._live.discard(key)
                self.disappeared += before > len(self._live)
            else:
                self._live.add(key)
                self.appeared += len(self._live) > before
            count = len(self._live)
        if count != before:
            log.info("%s: %d live publisher(s)", self.topic, count)
            self._on_change(count)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception as exc:  # session already closed
            log.debug("publisher watch close: %s", exc)


class BridgeNode:
    """Puts a running :class:`BridgeRunner` on a key-space :class:`Node`."""

    def __init__(self, runner: BridgeRunner, node: Node, config: BridgeNodeConfig | None = None,
                 clock: Callable[[], int] = time.time_ns) -> None:
        self.runner, self.node = runner, node
        self.config = cfg = config or BridgeNodeConfig()
        self._clock = clock
        ns = cfg.namespace
        prefix = ns.strip("/").replace("/", "_")
        self.odom_frame = f"{prefix}/odom" if prefix else "odom"
        self.base_frame = f"{prefix}/base_link" if prefix else "base_link"
        self.counters = collections.Counter()
        self._warn = RateLimitedLog(log, 2.0)
        pub = node.create_publisher
        self.p_odom = pub(topics.ODOM.resolve(ns), topics.ODOM.typename)
        self.p_tf = pub(topics.TF.resolve(ns), topics.TF.typename)
        self.p_status = pub(topics.VEHICLE_STATUS.resolve(ns), topics.VEHICLE_STATUS.typename)
        self.p_battery = pub(BATTERY.resolve(ns), BATTERY.typename)
        self.p_diag = pub(topics.DIAGNOSTICS.resolve(ns), topics.DIAGNOSTICS.typename)
        self.p_rx = self.p_tx = None
        if cfg.publish_frames:
            self.p_rx = pub(topics.CAN_RX.resolve(ns), topics.CAN_RX.typename)
            self.p_tx = pub(topics.CAN_TX.resolve(ns), topics.CAN_TX.typename)
        self.cmd_topic = topics.CONTROL_CMD.resolve(ns)
        self._alive = False
        self.watch = (PublisherWatch(node.session, node.domain_id, self.cmd_topic, self._on_publishers)
                      if cfg.watch_liveliness else None)
        sub = node.create_subscription
        # the newest command only: a bridge that falls behind must not work through a backlog
        # of old commands (each one also ticks the CAN loop)
        self.s_cmd = sub(self.cmd_topic, topics.CONTROL_CMD.typename, self._on_command, latest_only=True)
        self.s_enable = sub(topics.CONTROL_ENABLE.resolve(ns), topics.CONTROL_ENABLE.typename, self._on_enable)
        self.s_pose = sub(INITIAL_POSE.resolve(ns), INITIAL_POSE.typename, self._on_initial_pose)
        self._next: dict[str, float] = {}
        self._odom_event = threading.Event()
        if cfg.odom_on_frame:
            runner.core.on_odometry = self._odom_event.set

    # ---- inputs (Zenoh threads) ---------------------------------------------------------------
    def _on_publishers(self, count: int) -> None:
        alive = count > 0
        if alive != self._alive:
            self._alive = alive
            self.runner.liveliness(alive)
            if not alive:
                self.counters["liveliness_lost"] += 1

    @property
    def controller_alive(self) -> bool:
        return self._alive or self.watch is None

    def _on_command(self, msg: Any, info: MessageInfo) -> None:
        if "*" in info.key:
            self.counters["cmd_wildcard_rejected"] += 1
            self._warn.warning("command on wildcard key %s rejected", info.key)
            return
        self.counters["cmd_received"] += 1
        runner = self.runner
        ok = runner.submit_command(msg.throttle, msg.steer, msg.brake, bool(msg.reverse), bool(msg.hand_brake))
        if not ok:
            self.counters["cmd_rejected"] += 1
            return
        if self.config.auto_enable and self.controller_alive:
            gate = runner.core.gate
            if gate.state in (GateState.DISABLED, GateState.STOPPED) and gate.reason in AUTO_ENABLE_REASONS:
                if runner.enable(True):
                    self.counters["auto_enables"] += 1
                    # the command that triggered the enable counts for the fresh gate
                    runner.submit_command(msg.throttle, msg.steer, msg.brake, bool(msg.reverse),
                                          bool(msg.hand_brake))

    def _on_enable(self, msg: Any, info: MessageInfo) -> None:
        self.counters["enable_requests"] += 1
        ok = self.runner.enable(bool(msg.data))
        log.info("enable %s requested: gate %s", bool(msg.data), "ENABLED" if ok else "not enabled")

    def _on_initial_pose(self, msg: Any, info: MessageInfo) -> None:
        p = msg.pose.pose
        values = (p.position.x, p.position.y, msgs.yaw_from_quaternion(p.orientation))
        if not all(math.isfinite(v) for v in values):
            self.counters["initial_pose_rejected"] += 1
            return
        self.counters["initial_pose"] += 1
        self.runner.call(lambda now: self.runner.core.odometry.reset(*values))

    # ---- outputs ------------------------------------------------------------------------------
    def spin_once(self, now_mono_s: float | None = None, odom_fresh: bool = False) -> None:
        """Publish whatever is due (call at >= the highest rate). ``odom_fresh``: a WHEEL_ODOM
        just arrived; odometry then goes out at once if half its period has passed."""
        now = time.monotonic() if now_mono_s is None else now_mono_s
        cfg = self.config
        stamp = self._clock()
        state = None
        for name, rate in (("odom", cfg.odom_rate_hz), ("status", cfg.status_rate_hz),
                           ("battery", cfg.battery_rate_hz), ("diag", cfg.diagnostics_rate_hz)):
            due = self._next.get(name, 0.0)
            if name == "odom" and odom_fresh:
                due -= 0.5 / rate
            if now < due:
                continue
            self._next[name] = now + 1.0 / rate if name == "odom" and odom_fresh else \
                max(self._next.get(name, 0.0) + 1.0 / rate, now)
            state = state or self.runner.vehicle_state()
            getattr(self, f"_publish_{name}")(state, stamp)
        self._publish_frames()

    def run(self, stop: Callable[[], bool], period_s: float | None = None) -> None:
        """Publish until ``stop()`` or the runner's loop ends: sleep until the next item is
        due (at most ``period_s``), or, with ``odom_on_frame``, until a WHEEL_ODOM arrives."""
        period = period_s or 1.0 / max(self.config.odom_rate_hz, self.config.status_rate_hz)
        if self.config.publish_frames:  # raw frames leave at least every 20 ms
            period = min(period, 0.02)
        fresh = False
        while not stop() and self.runner.running:
            try:
                self.spin_once(odom_fresh=fresh)
            except Exception as exc:  # a bug in publishing must not end the bridge: count, log
                self.counters["publish_errors"] += 1
                self._warn.warning("publishing failed (%d so far): %r", self.counters["publish_errors"], exc)
            wait = min(period, max(0.0, min(self._next.values(), default=0.0) - time.monotonic()))
            if self.config.odom_on_frame:
                fresh = self._odom_event.wait(wait)
                self._odom_event.clear()
            else:
                time.sleep(wait)

    def _publish_odom(self, s: VehicleState, stamp: int) -> None:
        self.p_odom.publish(msgs.odometry(stamp, s.x_m, s.y_m, s.yaw_rad, s.speed_mps, s.yaw_rate_radps,
                                          self.odom_frame, self.base_frame), stamp)
        self.p_tf.publish(_tf(stamp, self.odom_frame, self.base_frame, s.x_m, s.y_m, s.yaw_rad), stamp)

    def _publish_status(self, s: VehicleState, stamp: int) -> None:
        VS = msgs.T("icoil_msgs/msg/VehicleStatus")
        faults = sum(1 << i for i, name in enumerate(FAULT_BITS) if name in s.faults)
        volts = s.battery_v if math.isfinite(s.battery_v) else 0.0
        self.p_status.publish(VS(header=msgs.header(stamp, self.base_frame), speed_mps=s.speed_mps,
                                 steering_angle_rad=s.steer_rad,
                                 gear=VS.GEAR_REVERSE if s.reverse_gear else VS.GEAR_FORWARD,
                                 enabled=s.car_enabled and s.gate_state == GateState.ENABLED,
                                 manual_mode=not s.auto_mode, estop=s.estop or s.gate_state == GateState.ESTOP,
                                 faults=faults, battery_voltage_v=volts), stamp)

    def _publish_battery(self, s: VehicleState, stamp: int) -> None:
        import numpy as np

        B = msgs.T("sensor_msgs/msg/BatteryState")
        nan = float("nan")
        self.p_battery.publish(B(
            header=msgs.header(stamp, self.base_frame), voltage=s.battery_v, temperature=nan,
            current=-s.battery_a if math.isfinite(s.battery_a) else nan, charge=nan, capacity=nan,
            design_capacity=nan, percentage=s.state_of_charge,
            power_supply_status=B.POWER_SUPPLY_STATUS_DISCHARGING, power_supply_health=B.POWER_SUPPLY_HEALTH_GOOD,
            power_supply_technology=B.POWER_SUPPLY_TECHNOLOGY_LIPO, present=math.isfinite(s.battery_v),
            cell_voltage=np.zeros(0, np.float32), cell_temperature=np.zeros(0, np.float32), location="", serial_number=""), stamp)

    def diagnostics(self) -> dict[str, Any]:
        """Every counter: the runner's (docs/can.md) and the node's."""
        diag = dict(self.runner.diagnostics())
        sub_stats = self.s_cmd.stats()
        diag.update({f"node_{k}": v for k, v in sorted(self.counters.items())})
        diag.update({"cmd_malformed": sub_stats["malformed"], "cmd_callback_errors": sub_stats["callback_errors"],
                     "controller_publishers": self.watch.count if self.watch else -1})
        return diag

    def _publish_diag(self, s: VehicleState, stamp: int) -> None:
        diag = self.diagnostics()
        level = {GateState.ENABLED: 0, GateState.DISABLED: 0, GateState.STOPPED: 1}.get(s.gate_state, 2)
        message = f"{s.gate_state.name} ({s.stop_reason.name})"
        self.p_diag.publish(msgs.diagnostic_array(stamp, [
            (level, f"{self.node.name}: vehicle bridge", message, self.runner.bus_config.channel, diag)]), stamp)

    def _publish_frames(self) -> None:
        core = self.runner.core
        if self.p_rx is None or not isinstance(core, TappedBridgeCore):
            return
        for tap, pub in ((core.rx_tap, self.p_rx), (core.tx_tap, self.p_tx)):
            while tap:
                stamp, can_id, data = tap.popleft()
                pub.publish(can_frame_msg(stamp, self.runner.bus_config.channel, can_id, data), stamp)

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()


def can_frame_msg(stamp: int, channel: str, can_id: int, data: bytes):
    """can_msgs/msg/Frame of a classic 11-bit data frame (data padded to 8 bytes)."""
    import numpy as np

    raw = bytes(data[:8]).ljust(8, b"\0")
    return msgs.T("can_msgs/msg/Frame")(header=msgs.header(stamp, channel), id=int(can_id), is_rtr=False,
                                        is_extended=False, is_error=False, dlc=len(data),
                                        data=np.frombuffer(raw, dtype=np.uint8).copy())


def _tf(stamp: int, parent: str, child: str, x: float, y: float, yaw: float):
    TS = msgs.T("geometry_msgs/msg/TransformStamped")
    q = msgs.quaternion_from_yaw(yaw)
    return msgs.T("tf2_msgs/msg/TFMessage")(transforms=[TS(
        header=msgs.header(stamp, parent), child_frame_id=child,
        transform=msgs.T("geometry_msgs/msg/Transform")(translation=msgs.vector3(x, y, 0.0), rotation=q))])
