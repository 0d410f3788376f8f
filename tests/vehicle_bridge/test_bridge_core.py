"""BridgeCore and EcuCore as pure cores, wired frame by frame in one simulated clock."""

from __future__ import annotations

import pytest

from vehicle_bridge import BridgeCore, EcuCore, GateState, StopReason
from vehicle_bridge.codec import CanFrame

MS = 1_000_000


def run(bridge: BridgeCore, ecu: EcuCore, start_ns: int, duration_s: float, command=None,
        tamper=None, step_ns: int = MS) -> int:
    """Advance both cores in 1 ms steps, delivering every frame to the other side."""
    now = start_ns
    for _ in range(int(duration_s * 1e9 / step_ns)):
        now += step_ns
        if command is not None and now % (50 * MS) == 0:
            bridge.on_command(now, *command)
        for frame in bridge.tick(now) if now >= bridge.next_deadline_ns() else []:
            ecu.on_can_frame(now, *frame)
        for frame in ecu.tick(now) if now >= ecu.next_deadline_ns() else []:
            if tamper is not None:
                frame = tamper(frame)
            if frame is not None:
                bridge.on_can_frame(now, *frame)
    return now


def engaged_pair():
    bridge, ecu = BridgeCore(), EcuCore()
    now = run(bridge, ecu, 0, 0.2)
    assert bridge.on_enable(now, True)
    now = run(bridge, ecu, now, 0.3, command=(0.0, 0.0, 0.0))
    assert ecu.safety.engaged and bridge.vehicle_state().car_enabled
    return bridge, ecu, now


def test_enable_refused_until_feedback_is_healthy():
    bridge, ecu = BridgeCore(), EcuCore()
    assert not bridge.on_enable(0, True)
    assert bridge.diagnostics()["enable_rejected"] == 1
    now = run(bridge, ecu, 0, 0.2)
    assert bridge.on_enable(now, True)


def test_closed_loop_pure_cores_follow_plant():
    bridge, ecu, now = engaged_pair()
    now = run(bridge, ecu, now, 2.0, command=(0.6, 0.4, 0.0))  # right turn
    st, true = bridge.vehicle_state(), ecu.plant.state()
    assert st.speed_mps == pytest.approx(0.6, abs=0.01)
    assert st.steer_rad == pytest.approx(-0.2, abs=1e-3)
    assert true.yaw_rad < -0.1
    assert (st.x_m, st.y_m, st.yaw_rad) == pytest.approx((true.x_m, true.y_m, true.yaw_rad), abs=0.02)


def _corrupt_checksum(frame: CanFrame) -> CanFrame:
    if frame.arbitration_id != 0x200:
        return frame
    data = bytearray(frame.data)
    data[7] ^= 0xFF
    return CanFrame(frame.arbitration_id, bytes(data))


def test_bad_checksums_counted_and_fault():
    bridge, ecu, now = engaged_pair()
    run(bridge, ecu, now, 0.2, command=(0.3, 0.0, 0.0), tamper=_corrupt_checksum)
    diag = bridge.diagnostics()
    assert diag["bad_checksum"] >= 3
    assert bridge.gate.state == GateState.FAULT and bridge.gate.reason == StopReason.RX_FAULT


def test_a_single_bad_checksum_is_counted_but_tolerated():
    bridge, ecu, now = engaged_pair()
    hits = []

    def once(frame):
        if frame.arbitration_id == 0x200 and not hits:
            hits.append(1)
            return _corrupt_checksum(frame)
        return frame
    run(bridge, ecu, now, 0.2, command=(0.3, 0.0, 0.0), tamper=once)
    assert bridge.diagnostics()["bad_checksum"] == 1
    assert bridge.gate.state == GateState.ENABLED


def test_counter_jumps_counted_and_fault():
    bridge, ecu, now = engaged_pair()

    # drop every other WHEEL_ODOM frame: each delivered frame is then a counter jump
    dropped = []

    def drop_alternate(frame):
        if frame.arbitration_id == 0x201:
            dropped.append(1)
            if len(dropped) % 2:
                return None
        return frame
    run(bridge, ecu, now, 0.3, command=(0.3, 0.0, 0.0), tamper=drop_alternate)
    assert bridge.diagnostics()["counter_jumps"] >= 3
    assert bridge.gate.state == GateState.FAULT


def test_unknown_ids_counted_not_raised():
    bridge = BridgeCore()
    for i in range(5):
        bridge.on_can_frame(i, 0x555, bytes(8))
    bridge.on_can_frame(6, 0x200, bytes(3))
    diag = bridge.diagnostics()
    assert diag["unknown_ids"] == 5 and diag["bad_length"] == 1


@pytest.mark.parametrize("side", [-1, 1])
def test_rx_timeout_is_max_of_ten_periods_and_bound(side):
    bridge, ecu, now = engaged_pair()
    assert bridge.rx.timeout_s("VEHICLE_STATUS") == pytest.approx(0.2)
    assert bridge.rx.timeout_s("BATTERY") == pytest.approx(1.0)
    last = run(bridge, ecu, now, 0.05, command=(0.2, 0.0, 0.0), tamper=lambda f: None)
    newest = min(bridge.rx.last_rx_ns("VEHICLE_STATUS"), bridge.rx.last_rx_ns("WHEEL_ODOM"))
    check = newest + int(0.2e9) + side * 2 * MS
    while last < check:
        last += 10 * MS
        bridge.on_command(min(last, check), 0.2, 0.0, 0.0)
        bridge.tick(min(last, check))
    if side < 0:
        assert bridge.gate.state == GateState.ENABLED
    else:
        assert bridge.gate.state == GateState.FAULT
        assert bridge.diagnostics()["rx_timeouts"] >= 1


def test_car_estop_latches_in_bridge():
    bridge, ecu, now = engaged_pair()
    ecu.press_estop(now)
    now = run(bridge, ecu, now, 0.1, command=(0.3, 0.0, 0.0))
    assert bridge.gate.state == GateState.ESTOP and bridge.vehicle_state().estop
    assert not bridge.reset_estop(now)  # refused while the car's button is pressed
    ecu.release_estop(now)
    now = run(bridge, ecu, now, 0.1, command=(0.3, 0.0, 0.0))
    assert bridge.gate.state == GateState.ESTOP  # still latched
    assert bridge.reset_estop(now) and bridge.on_enable(now, True)
    now = run(bridge, ecu, now, 0.3, command=(0.3, 0.0, 0.0))
    assert ecu.safety.engaged


def test_manual_mode_stops_bridge():
    bridge, ecu, now = engaged_pair()
    ecu.set_mode(now, False)
    now = run(bridge, ecu, now, 0.1, command=(0.3, 0.0, 0.0))
    assert bridge.gate.reason == StopReason.MANUAL_MODE
    assert not bridge.on_enable(now, True)


def test_heartbeat_carries_gate_state():
    bridge = BridgeCore()
    frames = bridge.tick(0)
    hb = [bridge.codec.decode(*f) for f in frames if f.arbitration_id == 0x101][0]
    assert hb.signals["CTRL_STATE"] == GateState.DISABLED
    assert hb.signals["STOP_REASON"] == StopReason.NOT_ENABLED


def test_stop_frame_is_sent_at_the_stale_deadline_not_the_next_period():
    bridge, ecu, now = engaged_pair()
    bridge.on_command(now, 0.3, 0.0, 0.0)
    deadline = bridge.next_deadline_ns()
    assert deadline <= now + int(bridge.config.gate.cmd_timeout_s * 1e9) + 1


def test_odometry_never_counts_an_interval_twice():
    """A sample stamped before the last one (a late loop's frames, stamped out of order) adds
    nothing and leaves the clock where it was; before, it moved the clock back and the next
    sample integrated the same interval again."""
    from vehicle_bridge.odometry import OdometryIntegrator

    odo = OdometryIntegrator(max_dt_s=1.5)
    odo.update(0, 1.0, 0.0)
    odo.update(1_000_000_000, 1.0, 0.0)          # 1 s at 1 m/s
    odo.update(500_000_000, 1.0, 0.0)            # out of order: ignored
    pose = odo.update(1_100_000_000, 1.0, 0.0)   # 0.1 s more, not 0.6 s
    assert pose.x_m == pytest.approx(1.1)
    assert odo.distance_m == pytest.approx(1.1)
