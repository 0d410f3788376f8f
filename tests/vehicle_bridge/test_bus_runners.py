"""Buses and runners over python-can's virtual bus: safe exit, error handling, stop latency,
and the bridge + ECU + kinematic plant closed loop."""

from __future__ import annotations

import errno
import time

import can
import pytest

from vehicle_bridge import (BridgeCore, BridgeRunner, BusConfig, BusOpenError, CanCodec, CanPort,
                            EcuRunner, GateState, StopReason, open_bus)
from vehicle_bridge.codec import CanFrame

CODEC = CanCodec()
DRIVE_ID = CODEC.frame_id("DRIVE_CMD")


class FailingBus(can.BusABC):
    """Stands in for a kernel socket that answers ENOBUFS / bus-off (not available here)."""

    def __init__(self, error: Exception, **kwargs) -> None:
        super().__init__(channel="failing", **kwargs)
        self.error = error

    def send(self, msg, timeout=None):
        raise self.error

    def _recv_internal(self, timeout):
        return can.Message(arbitration_id=0x40, is_error_frame=True), False


def wait_for(pred, timeout_s=2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_unknown_interface_raises_open_error():
    with pytest.raises(BusOpenError):
        open_bus(BusConfig(interface="carrier-pigeon"))


def test_port_whitelist_and_safe_exit(channel):
    cfg = BusConfig(interface="virtual", channel=channel)
    core = BridgeCore()
    with can.Bus(interface="virtual", channel=channel) as listener:
        with CanPort(cfg, tx_ids=[DRIVE_ID], safe_frames=core.stop_frames) as port:
            assert not port.send(CanFrame(0x123, bytes(8)))
            assert not port.send(CanFrame(DRIVE_ID, bytes(7)))
            assert port.counters.tx_rejected == 2
        assert not port.is_open
        msg = listener.recv(1.0)
        assert msg is not None and listener.recv(0.05) is None  # only the stop frame went out
        s = CODEC.decode(msg.arbitration_id, bytes(msg.data)).signals
        assert s["ENABLE"] == 0 and s["THROTTLE"] == 0 and s["BRAKE"] == 1.0


@pytest.mark.parametrize("error, counter", [
    (OSError(errno.ENOBUFS, "No buffer space available"), "tx_enobufs"),
    (can.CanOperationError("Transmit failed", error_code=errno.ENETDOWN), "bus_off"),
    (can.CanOperationError("something else"), "tx_errors"),
])
def test_send_errors_are_counted_not_raised(error, counter):
    bus = FailingBus(error)
    port = CanPort(BusConfig(), tx_ids=[DRIVE_ID], bus=bus)
    core = BridgeCore()
    for i in range(5):
        core.on_tx_result(i, port.send(CanFrame(DRIVE_ID, bytes(8))))
    assert getattr(port.counters, counter) == 5 and core.diagnostics()["bus_errors"] == 5
    assert port.recv(0.0) is None and port.counters.bus_off >= 1  # bus-off error frame
    port.close()
    assert bus._is_shutdown


def test_consecutive_tx_errors_fault_the_gate():
    core = BridgeCore()
    core.gate.on_enable(0, True)
    for i in range(core.config.max_consecutive_tx_errors):
        core.on_tx_result(i, False)
    assert core.gate.state == GateState.FAULT and core.gate.reason == StopReason.BUS_ERROR


def drive_frames(listener, until_s):
    """(t_monotonic, decoded signals) of DRIVE_CMD frames received until ``until_s``."""
    out = []
    while time.monotonic() < until_s:
        msg = listener.recv(0.01)
        if msg is not None and msg.arbitration_id == DRIVE_ID:
            out.append((time.monotonic(), CODEC.decode(DRIVE_ID, bytes(msg.data)).signals))
    return out


def stop_latencies(br, listener, trials: int = 3) -> list[float]:
    """Seconds from the last command to the first stop frame on the bus, per trial, sorted
    (median of 3: one scheduling hiccup on a loaded host is not a bug). Re-enables between trials."""
    latencies = []
    for trial in range(trials):
        if trial:
            assert br.enable()
            for _ in range(4):
                br.submit_command(0.6, -0.5, 0.0)
                time.sleep(0.05)
        while listener.recv(0.0) is not None:
            pass
        br.submit_command(0.6, -0.5, 0.0)
        t_last = time.monotonic()
        stops = [t for t, s in drive_frames(listener, t_last + 0.3)
                 if s["ENABLE"] == 0 and s["THROTTLE"] == 0 and s["BRAKE"] == 1]
        assert stops, "no stop frame after the last command"
        latencies.append(stops[0] - t_last)
    return sorted(latencies)


def test_hil_virtual_bus_closed_loop(channel):
    """Silent until enabled, moves on command, feedback follows, stop < 100 ms after the last
    command, e-stop latches, and exit leaves the car stopped."""
    cfg = BusConfig(interface="virtual", channel=channel)
    with can.Bus(interface="virtual", channel=channel) as listener, \
            EcuRunner(cfg, max_lifetime_s=20) as ecu, BridgeRunner(cfg, max_lifetime_s=20) as br:
        assert wait_for(lambda: br.vehicle_state().valid)
        for _ in range(10):  # commands without enable: the car does not move
            br.submit_command(0.8, 0.0, 0.0)
            time.sleep(0.02)
        assert ecu.plant_state().speed_mps == 0.0 and not ecu.core.safety.engaged

        assert br.enable()
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            br.submit_command(0.6, -0.5, 0.0)  # left
            time.sleep(0.05)
        st, true = br.vehicle_state(), ecu.plant_state()
        assert true.speed_mps == pytest.approx(0.6, abs=0.01) and true.yaw_rad > 0.3
        assert st.speed_mps == pytest.approx(true.speed_mps, abs=0.02)
        assert st.steer_rad == pytest.approx(0.25, abs=0.01)
        assert (st.x_m, st.y_m, st.yaw_rad) == pytest.approx((true.x_m, true.y_m, true.yaw_rad),
                                                             abs=0.05)

        latencies = stop_latencies(br, listener)
        assert latencies[1] <= 0.100 and latencies[2] < 0.2, f"stop latencies {latencies}"
        assert br.diagnostics()["stale"] == 3
        assert wait_for(lambda: abs(ecu.plant_state().speed_mps) < 1e-6)

        assert br.enable()
        br.submit_command(0.3, 0.0, 0.0)
        br.estop()
        for _ in range(5):
            br.submit_command(0.3, 0.0, 0.0)
            time.sleep(0.02)
        assert not br.enable() and br.vehicle_state().gate_state == GateState.ESTOP
        assert br.reset_estop() and br.enable()
        for _ in range(15):
            br.submit_command(0.3, 0.0, 0.0)
            time.sleep(0.02)
        assert ecu.core.safety.engaged
        br.stop()
        assert wait_for(lambda: not ecu.core.safety.engaged)
        diag = br.diagnostics()
        assert diag["bad_checksum"] == 0 and diag["counter_jumps"] == 0 and diag["loop_errors"] == 0


def test_frame_times_follow_the_bus_and_never_go_back():
    """A loop that wakes 2 s late stamps a queued frame with its bus time (2 s ago), not now;
    a frame whose timestamp is implausible (from the future) is stamped now, and a frame after
    it is never stamped earlier (the odometry would count the interval twice)."""
    from types import SimpleNamespace

    from vehicle_bridge.runner import CoreRunner

    clock = [50_000_000_000]
    runner = CoreRunner(BridgeCore(), BusConfig(interface="virtual", channel="unused"), tx_ids=[],
                        clock=lambda: clock[0])
    at = lambda age_s: SimpleNamespace(timestamp=time.time() - age_s)  # noqa: E731
    assert runner._frame_time_ns(at(2.0)) == pytest.approx(clock[0] - 2e9, abs=5e7)
    clock[0] += 10_000_000
    assert runner._frame_time_ns(at(-5.0)) == clock[0]      # from the future: now
    assert runner._frame_time_ns(at(0.5)) == clock[0]       # not before the frame above
    clock[0] += 1_000_000_000
    assert runner._frame_time_ns(at(0.0)) == pytest.approx(clock[0], abs=5e7)


def test_a_late_loop_reads_every_queued_frame_before_it_ticks(channel):
    """Five frames queue while the loop is held up (here: its lock held for 0.2 s); the first
    tick after it has seen all five, so its timeout checks judge the newest frame, not the
    oldest (the ECU disengaged on a stale command with fresh ones queued behind it)."""
    from vehicle_bridge.runner import CoreRunner

    class Core:
        def __init__(self):
            self.seen, self.ticks, self.next_ns = 0, [], 0

        def on_can_frame(self, now_ns, can_id, data):
            self.seen += 1

        def next_deadline_ns(self):
            return self.next_ns

        def tick(self, now_ns):
            self.ticks.append(self.seen)
            self.next_ns = now_ns + 5_000_000
            return []

    core = Core()
    with can.Bus(interface="virtual", channel=channel) as sender, \
            CoreRunner(core, BusConfig(interface="virtual", channel=channel), tx_ids=[]) as runner:
        time.sleep(0.1)
        with runner._lock:
            for i in range(5):
                sender.send(can.Message(arbitration_id=0x100 + i, data=bytes(8), is_extended_id=False))
            time.sleep(0.2)
        deadline = time.monotonic() + 2.0
        while core.seen < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
        with runner._lock:
            ticks = list(core.ticks)
    assert core.seen == 5
    assert [n for n in ticks if n > 0][0] == 5, ticks
