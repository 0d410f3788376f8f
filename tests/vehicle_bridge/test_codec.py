"""Codec: round trips, clamping, checksum and counter handling, bad frames as values."""

from __future__ import annotations

import math

import pytest

from vehicle_bridge import CanCodec, EncodeError, crc8_j1850, frame_checksum
from vehicle_bridge.codec import frame_counter


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec()


def test_crc8_check_value():
    assert crc8_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value


def test_every_message_round_trips_at_mid_range(codec):
    for name in codec.message_names:
        limits = codec.limits(name)
        signals = {}
        for sig, (lo, hi) in limits.items():
            value = lo + 0.3 * (hi - lo)
            integer = lo.is_integer() and hi.is_integer() and hi - lo >= 2
            signals[sig] = float(round(value)) if integer else round(value, 2) if hi - lo > 1 else hi
        frame = codec.encode(name, signals, counter=7)
        decoded = codec.decode(*frame)
        assert decoded.valid and decoded.name == name and decoded.counter == 7
        for sig, value in signals.items():
            assert decoded.signals[sig] == pytest.approx(value, abs=0.005), (name, sig)


def test_drive_cmd_scales(codec):
    frame = codec.encode("DRIVE_CMD", {"THROTTLE": 0.1234, "BRAKE": 0.5, "STEER_ANGLE_CMD": -0.4321,
                                       "ENABLE": 1, "REVERSE": 1}, counter=3)
    s = codec.decode(*frame).signals
    assert s["THROTTLE"] == pytest.approx(0.1234, abs=1e-4)
    assert s["STEER_ANGLE_CMD"] == pytest.approx(-0.4321, abs=1e-4)
    assert s["ENABLE"] == 1 and s["REVERSE"] == 1 and s["HAND_BRAKE"] == 0


@pytest.mark.parametrize("value, expected", [(-0.61, -0.6), (0.59, 0.59), (5.0, 0.6)])
def test_encode_clamps_to_dbc_range(codec, value, expected):
    before = codec.stats.clamped_signals
    frame = codec.encode("DRIVE_CMD", {"STEER_ANGLE_CMD": value}, counter=0)
    assert codec.decode(*frame).signals["STEER_ANGLE_CMD"] == pytest.approx(expected, abs=1e-4)
    assert codec.stats.clamped_signals - before == (0 if value == expected else 1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_encode_rejects_non_finite(codec, bad):
    with pytest.raises(EncodeError):
        codec.encode("DRIVE_CMD", {"THROTTLE": bad}, counter=0)


def test_encode_rejects_unknown_message_and_signal(codec):
    with pytest.raises(EncodeError):
        codec.encode("NOPE", {}, counter=0)
    with pytest.raises(ValueError):  # EncodeError is a ValueError
        codec.encode("DRIVE_CMD", {"THROTLE": 1.0}, counter=0)


def test_counter_wraps_and_checksum_covers_id_and_payload(codec):
    frame = codec.encode("DRIVE_CMD", {}, counter=17)
    assert frame_counter(frame.data) == 1
    assert frame.data[7] == frame_checksum(frame.arbitration_id, frame.data)
    # the same payload under another id has another checksum (the id is covered)
    assert frame_checksum(0x101, frame.data) != frame.data[7]


def test_every_single_bit_flip_is_detected(codec):
    frame = codec.encode("VEHICLE_STATUS", {"SPEED": 0.7, "STEER_ANGLE": 0.2, "MODE": 1}, counter=4)
    before = codec.stats.bad_checksum
    for bit in range(64):
        data = bytearray(frame.data)
        data[bit // 8] ^= 1 << (bit % 8)
        decoded = codec.decode(frame.arbitration_id, bytes(data))
        assert not decoded.valid and decoded.reason == "bad_checksum"
    assert codec.stats.bad_checksum - before == 64


def test_unknown_id_and_bad_length_are_counted_not_raised(codec):
    before = (codec.stats.unknown_id, codec.stats.bad_length)
    assert codec.decode(0x7FF, bytes(8)).reason == "unknown_id"
    frame = codec.encode("WHEEL_ODOM", {}, counter=0)
    assert codec.decode(frame.arbitration_id, frame.data[:7]).reason == "bad_length"
    assert (codec.stats.unknown_id, codec.stats.bad_length) == (before[0] + 1, before[1] + 1)


def test_dbc_periods(codec):
    assert codec.period_s("DRIVE_CMD") == 0.02
    assert codec.period_s("CTRL_HEARTBEAT") == 0.05
    assert codec.period_s("BATTERY") == 0.1
