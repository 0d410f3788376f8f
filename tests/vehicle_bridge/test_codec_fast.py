"""The codec's fast path (plain integer packing of Intel signals) gives the same bits and the
same values as cantools, for every message of the DBC, in and out of range, and for random
payloads; the table-driven frame checksum equals the CRC over id + data."""

from __future__ import annotations

import random

from vehicle_bridge.codec import CanCodec, crc8_j1850, frame_checksum


def test_fast_path_covers_every_message_and_matches_cantools():
    fast, ref = CanCodec(), CanCodec(fast=False)
    assert all(layout is not None for layout in fast._fast.values())
    rng = random.Random(6)
    for name in fast.message_names:
        limits = fast.limits(name)
        for _ in range(500):
            signals = {k: rng.choice((lo, hi, 0.0)) if rng.random() < 0.2 else
                       rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo)) for k, (lo, hi) in limits.items()}
            counter = rng.randrange(40)
            a, b = fast.encode(name, signals, counter), ref.encode(name, signals, counter)
            assert a == b, (name, signals)
            assert fast.decode(*a) == ref.decode(*b)
            noise = bytes(rng.randrange(256) for _ in range(7))
            noise += bytes([frame_checksum(a.arbitration_id, noise)])
            assert fast.decode(a.arbitration_id, noise) == ref.decode(a.arbitration_id, noise)
    assert fast.stats.clamped_signals == ref.stats.clamped_signals > 0


def test_frame_checksum_is_the_crc_over_id_and_data():
    rng = random.Random(7)
    for _ in range(500):
        can_id, data = rng.randrange(2048), bytes(rng.randrange(256) for _ in range(8))
        assert frame_checksum(can_id, data) == crc8_j1850(bytes((can_id >> 8, can_id & 0xFF)) + data[:7])
    assert crc8_j1850(b"123456789") == 0x4B
