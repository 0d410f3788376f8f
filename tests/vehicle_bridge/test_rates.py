"""CAN rate profiles (vehicle_bridge/rates.py): the periods reach every timer, the rules that
depend on a period are derived from it, and the HIL profile keeps the safety promises on a
real runner pair (virtual bus): stop < 100 ms after the last command, odometry follows."""

from __future__ import annotations

import time

import can
import pytest

from vehicle_bridge import BridgeCore, BridgeRunner, BusConfig, CanCodec, EcuRunner
from vehicle_bridge.bridge import RX_MESSAGES
from vehicle_bridge.ecu import EcuCore
from vehicle_bridge.errors import ConfigError, DbcError
from vehicle_bridge.plant import KinematicPlant
from vehicle_bridge.rates import PROFILES, bridge_config, ecu_config, profile_periods
from vehicle_bridge.safety import GateConfig

from .test_bus_runners import stop_latencies, wait_for


def test_codec_period_overrides_and_their_checks():
    codec = CanCodec(periods_s={"DRIVE_CMD": 0.05})
    assert codec.period_s("DRIVE_CMD") == 0.05 and codec.period_s("CTRL_HEARTBEAT") == 0.05
    with pytest.raises(DbcError):
        CanCodec(periods_s={"NO_SUCH_FRAME": 0.05})
    with pytest.raises(DbcError):
        CanCodec(periods_s={"DRIVE_CMD": 0.0})
    with pytest.raises(ConfigError):
        profile_periods("turbo")


def test_nominal_profile_derives_exactly_the_documented_defaults():
    b, e = bridge_config(), ecu_config()
    assert b.gate == GateConfig() and b.periods_s == () and e.periods_s == ()
    assert e.safety.cmd_timeout_s == pytest.approx(0.1) and e.safety.heartbeat_timeout_s == pytest.approx(0.25)
    assert e.plant_step_s == 0.005 and not e.tick_on_command
    core = BridgeCore(b)
    assert core.rx.timeout_s("VEHICLE_STATUS") == pytest.approx(0.2) and core.rx.timeout_s("BATTERY") == 1.0
    assert core.odometry._max_dt_ns == 200_000_000


def test_hil_profile_rules_scale_with_the_periods():
    b, e = bridge_config("hil"), ecu_config("hil")
    assert dict(b.periods_s) == dict(PROFILES["hil"]) == dict(e.periods_s)
    # per-frame limits: the same rate per second at 20 Hz as at 50 Hz
    assert b.gate.max_steer_step_rad == pytest.approx(4.0 * 0.05)
    assert b.gate.max_throttle_step == pytest.approx(5.0 * 0.05)
    assert b.gate.cmd_timeout_s == pytest.approx(0.08)  # the controller's rate, not the bus's
    assert (b.gate.window_s, b.gate.max_steer_window_rad) == (0.1, 0.5)
    assert e.safety.cmd_timeout_s == pytest.approx(0.125) and e.safety.heartbeat_timeout_s == pytest.approx(0.5)
    assert e.plant_step_s == 0.05 and e.tick_on_command
    core = BridgeCore(b)
    assert [core.rx.timeout_s(n) for n in RX_MESSAGES] == pytest.approx([0.5, 0.5, 10.0, 10.0])
    assert core.odometry._max_dt_ns == 500_000_000
    s = bridge_config("hil", 3.0)
    assert s.gate.cmd_timeout_s == pytest.approx(0.24) and s.car_engage_grace_s == pytest.approx(0.9)
    assert BridgeCore(s).rx.timeout_s("WHEEL_ODOM") == pytest.approx(1.5)
    es = ecu_config("hil", 3.0)
    assert es.safety.cmd_timeout_s == pytest.approx(0.375) and es.safety.heartbeat_timeout_s == pytest.approx(1.5)
    with pytest.raises(ConfigError):
        ecu_config("hil", 0.9)


def test_ecu_applies_a_command_at_once_with_a_coarse_plant_step():
    ecu = EcuCore(KinematicPlant(), ecu_config("hil"))
    codec = CanCodec(periods_s=dict(profile_periods("hil")))
    t = 1_000_000_000
    ecu.tick(t)
    assert ecu.next_deadline_ns() == t + 50_000_000
    f = codec.encode("DRIVE_CMD", {"THROTTLE": 0.5, "STEER_ANGLE_CMD": 0.0, "ENABLE": 0}, 0)
    ecu.on_can_frame(t + 1_000_000, *f)
    assert ecu.next_deadline_ns() == 0  # tick now: the actuation must not wait for the step
    ecu.tick(t + 2_000_000)
    assert ecu.next_deadline_ns() == t + 50_000_000


def test_hil_profile_closed_loop_stops_within_100_ms(channel):
    cfg = BusConfig(interface="virtual", channel=channel)
    with can.Bus(interface="virtual", channel=channel) as listener, \
            EcuRunner(cfg, EcuCore(KinematicPlant(), ecu_config("hil")), max_lifetime_s=15) as ecu, \
            BridgeRunner(cfg, bridge_config("hil"), max_lifetime_s=15) as br:
        assert wait_for(lambda: br.vehicle_state().valid)
        assert br.enable()
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            br.submit_command(0.6, -0.5, 0.0)
            time.sleep(0.05)
        st, true = br.vehicle_state(), ecu.plant_state()
        assert true.speed_mps == pytest.approx(0.6, abs=0.01) and ecu.core.safety.engaged
        assert (st.x_m, st.y_m, st.yaw_rad) == pytest.approx((true.x_m, true.y_m, true.yaw_rad), abs=0.05)
        latencies = stop_latencies(br, listener)
        assert latencies[1] <= 0.100 and latencies[2] < 0.2, f"stop latencies {latencies}"


def test_hil_bridge_sends_a_fresh_command_at_once_but_not_faster_than_half_a_period():
    codec = CanCodec(periods_s=dict(profile_periods("hil")))
    core = BridgeCore(bridge_config("hil"))
    t = 1_000_000_000
    core.tick(t)  # first drive + heartbeat frames at t
    assert core.next_deadline_ns() == t + 50_000_000
    assert core.on_command(t + 10_000_000, 0.5, 0.0, 0.0)
    assert core.next_deadline_ns() == t + 25_000_000  # half a period after the last drive frame
    assert core.tick(t + 20_000_000) == []
    frames = core.tick(t + 25_000_000)
    assert [f.arbitration_id for f in frames] == [codec.frame_id("DRIVE_CMD")]
    assert core.next_deadline_ns() == t + 75_000_000  # the grid restarts from the early frame
    assert not BridgeCore(bridge_config()).config.drive_on_command  # nominal: 50 Hz grid only


def test_hil_ecu_sends_feedback_when_the_plant_reports_a_new_state():
    codec = CanCodec(periods_s=dict(profile_periods("hil")))
    ecu = EcuCore(KinematicPlant(), ecu_config("hil"))
    t = 1_000_000_000
    assert len(ecu.tick(t)) == 4
    ecu.on_plant_state(t + 5_000_000)
    assert ecu.next_deadline_ns() == t + 25_000_000
    names = [codec.decode(*f).name for f in ecu.tick(t + 25_000_000)]
    assert names == ["VEHICLE_STATUS", "WHEEL_ODOM"]
    ecu.on_plant_state(t + 30_000_000)  # too soon after the last: waits for half a period
    assert ecu.next_deadline_ns() == t + 50_000_000
    nominal = EcuCore(KinematicPlant(), ecu_config())
    nominal.tick(t)
    nominal.on_plant_state(t + 1)
    assert nominal.next_deadline_ns() == t + 5_000_000  # nominal: the DBC grid and the 5 ms plant step


def test_car_disengaged_sends_the_stop_at_once_and_a_re_enable_is_a_fresh_edge():
    """The car drops out on its own command timeout (frames lost); the bridge stops with
    CAR_DISENGAGED, its ENABLE = 0 frame leaves in that tick, and the next enable (what
    --auto-enable does) engages the car again through a new rising edge."""
    br, ecu = BridgeCore(bridge_config("hil")), EcuCore(KinematicPlant(), ecu_config("hil"))
    drive_id = br.codec.frame_id("DRIVE_CMD")
    t, step = 1_000_000_000, 25_000_000

    def run(n, deliver=True):
        nonlocal t
        sent = []
        for _ in range(n):
            t += step
            br.on_command(t, 0.3, 0.0, 0.0)
            for f in ecu.tick(t):
                br.on_can_frame(t, *f)
            for f in br.tick(t):
                sent.append(f)
                if deliver or f.arbitration_id != drive_id:
                    ecu.on_can_frame(t, *f)
        return sent

    run(4)
    assert br.on_enable(t, True)
    run(8)
    assert ecu.safety.engaged and br.gate.state.name == "ENABLED"
    run(60, deliver=False)  # DRIVE_CMD lost: the car times out, the bridge sees ENABLED = 0
    assert not ecu.safety.engaged and br.gate.reason.name == "CAR_DISENGAGED"
    enables = [br.codec.decode(*f).signals["ENABLE"] for f in run(2) if f.arbitration_id == drive_id]
    assert enables and all(e == 0 for e in enables)
    assert br.on_enable(t, True)
    run(8)
    assert ecu.safety.engaged and br.gate.state.name == "ENABLED"
