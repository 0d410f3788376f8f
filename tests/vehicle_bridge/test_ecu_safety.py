"""The car's own rules: silent until a rising enable edge, stops on lost heartbeat/stale command."""

from __future__ import annotations

import pytest

from vehicle_bridge import Actuation, EcuSafety, EcuSafetyConfig, EcuState

MS = 1_000_000
GO = Actuation(0.5, 0.0, 0.2, False, False)
CFG = EcuSafetyConfig()


def engaged() -> tuple[EcuSafety, int]:
    ecu = EcuSafety(CFG)
    ecu.on_heartbeat(0)
    ecu.on_drive(0, GO, False)
    ecu.on_drive(10 * MS, GO, True)
    assert ecu.engaged
    return ecu, 10 * MS


def assert_stopped(act: Actuation) -> None:
    assert act.throttle == 0.0 and act.brake == CFG.stop_brake


def test_silent_until_rising_edge():
    ecu = EcuSafety(CFG)
    ecu.on_heartbeat(0)
    ecu.on_drive(0, GO, True)  # first frame seen: no edge, even with ENABLE=1
    ecu.on_drive(10 * MS, GO, True)
    assert not ecu.engaged
    assert_stopped(ecu.step(10 * MS))


def test_engage_needs_heartbeat():
    ecu = EcuSafety(CFG)
    ecu.on_drive(0, GO, False)
    ecu.on_drive(10 * MS, GO, True)
    assert not ecu.engaged and ecu.counters.engage_rejected == 1


@pytest.mark.parametrize("side", [-1, 1])
def test_stale_command(side):
    ecu, now = engaged()
    ecu.on_heartbeat(now + 50 * MS)
    act = ecu.step(now + int(CFG.cmd_timeout_s * 1e9) + side * MS)
    if side < 0:
        assert act == GO
    else:
        assert_stopped(act)
        assert ecu.flags["CMD_STALE"] and ecu.last_stop == "cmd_stale"


@pytest.mark.parametrize("side", [-1, 1])
def test_heartbeat_lost(side):
    ecu, now = engaged()
    t = int(CFG.heartbeat_timeout_s * 1e9) + side * MS
    for k in range(1, t // (20 * MS) + 1):  # fresh commands all along
        ecu.on_drive(k * 20 * MS, GO, True)
    ecu.on_drive(t, GO, True)
    act = ecu.step(t)
    if side < 0:
        assert act == GO
    else:
        assert_stopped(act)
        assert ecu.last_stop == "heartbeat_lost"


def test_stop_latches_until_a_new_edge():
    ecu, now = engaged()
    assert_stopped(ecu.step(now + 200 * MS))
    ecu.on_heartbeat(now + 210 * MS)
    ecu.on_drive(now + 210 * MS, GO, True)  # fresh, still ENABLE=1: not an edge
    assert not ecu.engaged
    ecu.on_drive(now + 220 * MS, GO, False)
    ecu.on_drive(now + 230 * MS, GO, True)
    assert ecu.engaged and ecu.step(now + 230 * MS) == GO


def test_estop_latches():
    ecu, now = engaged()
    ecu.press_estop(now)
    assert ecu.state == EcuState.ESTOP
    ecu.on_drive(now + MS, GO, False)
    ecu.on_drive(now + 2 * MS, GO, True)
    assert_stopped(ecu.step(now + 2 * MS))
    ecu.release_estop(now + 3 * MS)
    ecu.on_drive(now + 4 * MS, GO, True)
    assert not ecu.engaged
    ecu.on_drive(now + 5 * MS, GO, False)
    ecu.on_drive(now + 6 * MS, GO, True)
    assert ecu.engaged


@pytest.mark.parametrize("side", [-1, 1])
def test_car_clamps_steer(side):
    ecu, now = engaged()
    steer = CFG.max_steer_rad + side * 0.01
    ecu.on_drive(now + MS, Actuation(0.1, 0.0, steer, False, False), True)
    assert ecu.step(now + MS).steer_rad == pytest.approx(min(steer, CFG.max_steer_rad))
    assert ecu.flags["CMD_OUT_OF_RANGE"] == (side > 0)


def test_manual_mode_disengages_and_blocks():
    ecu, now = engaged()
    ecu.set_mode(now, False)
    assert not ecu.engaged
    ecu.on_drive(now + MS, GO, False)
    ecu.on_drive(now + 2 * MS, GO, True)
    assert not ecu.engaged
