"""Encode and decode scale-car CAN frames (dbc/scale_car.dbc) with cantools.

Every frame of the protocol is 8 bytes; a 4-bit rolling counter sits in bits 52..55 (high
nibble of byte 6) and an 8-bit checksum fills byte 7. The checksum is CRC-8/SAE-J1850
(polynomial 0x1D, init 0xFF, no reflection, final xor 0xFF; check value of b"123456789" is
0x4B) over ``[id >> 8, id & 0xFF, data[0], ..., data[6]]`` with the 11-bit identifier.

The codec clamps every physical value to the signal's DBC [min, max] itself (cantools with
``strict=False`` does not clamp) and reports clamping in ``stats``. Decoding never raises:
a bad frame comes back as ``DecodedFrame(valid=False, reason=...)`` and is counted.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Mapping, NamedTuple

import cantools

from .errors import DbcError, EncodeError

log = logging.getLogger(__name__)

FRAME_LENGTH_BYTES = 8
COUNTER_MODULO = 16
COUNTER_SIGNAL = "COUNTER"
CHECKSUM_SIGNAL = "CHECKSUM"


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_J1850 = _crc8_table(0x1D)


def crc8_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850 of ``data`` (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        crc = _CRC8_J1850[crc ^ byte]
    return crc ^ 0xFF


@functools.lru_cache(maxsize=256)
def _crc_after_id(arbitration_id: int) -> int:
    """The CRC register after the id's two bytes (init 0xFF, no final xor)."""
    crc = 0xFF
    for byte in ((arbitration_id >> 8) & 0xFF, arbitration_id & 0xFF):
        crc = _CRC8_J1850[crc ^ byte]
    return crc


def frame_checksum(arbitration_id: int, data: bytes) -> int:
    """The protocol checksum of a frame: CRC-8/SAE-J1850 over id (2 bytes, big endian) + data[0:7]."""
    crc, table = _crc_after_id(arbitration_id), _CRC8_J1850
    for byte in data[:7]:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def frame_counter(data: bytes) -> int:
    """The 4-bit rolling counter of a frame (bits 52..55)."""
    return (data[6] >> 4) & 0x0F


class CanFrame(NamedTuple):
    """A classic CAN frame: 11-bit id and payload bytes."""

    arbitration_id: int
    data: bytes


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """Result of decoding one frame; ``signals`` is empty unless ``valid``."""

    valid: bool
    arbitration_id: int
    name: str = ""
    signals: Mapping[str, float] = field(default_factory=dict)
    counter: int = -1
    reason: str = ""


@dataclass
class CodecStats:
    """Counters kept by a codec (monotonic, never reset by the codec)."""

    encoded: int = 0
    decoded: int = 0
    clamped_signals: int = 0
    unknown_id: int = 0
    bad_length: int = 0
    bad_checksum: int = 0
    decode_error: int = 0


class _Field(NamedTuple):
    """One Intel (little-endian) integer signal of an 8-byte frame, for the struct-free fast path."""

    name: str
    shift: int
    mask: int
    sign_bit: int        # 0 for unsigned
    to_raw: object       # cantools' own conversion (same rounding as cantools' encode)
    to_scaled: object


def _fast_layout(msg) -> tuple[_Field, ...] | None:
    """The fast-path layout of ``msg``, or None when a signal is big-endian, float or
    multiplexed (then cantools encodes and decodes that message)."""
    fields = []
    for sig in msg.signals:
        if sig.byte_order != "little_endian" or sig.conversion.is_float or sig.multiplexer_ids \
                or sig.is_multiplexer:
            return None
        fields.append(_Field(sig.name, sig.start, (1 << sig.length) - 1,
                             (1 << (sig.length - 1)) if sig.is_signed else 0,
                             sig.conversion.numeric_scaled_to_raw,  # numbers in, as our encode gives
                             functools.partial(sig.conversion.raw_to_scaled, decode_choices=False)))
    return tuple(fields)


def default_dbc_path() -> Path:
    """Path of the packaged ``dbc/scale_car.dbc``."""
    return Path(str(resources.files("vehicle_bridge") / "dbc" / "scale_car.dbc"))


class CanCodec:
    """Encoder/decoder for the frames of one DBC, with counter and checksum handling."""

    def __init__(self, dbc_path: str | Path | None = None,
                 periods_s: Mapping[str, float] | None = None, *, fast: bool = True) -> None:
        """``periods_s`` overrides the DBC's nominal cycle time of some messages (s), e.g. the
        HIL rate profile (vehicle_bridge/rates.py); both ends of a bus must use the same.
        ``fast``: pack/unpack Intel integer signals with plain integer arithmetic (the same
        bits and values as cantools, tested; about 3x cheaper); False: cantools for all."""
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            self._db = cantools.database.load_file(str(path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise DbcError(f"cannot load DBC {path}: {exc}") from exc
        self._by_name = {m.name: m for m in self._db.messages}
        self._by_id = {m.frame_id: m for m in self._db.messages}
        self._limits: dict[str, dict[str, tuple[float, float]]] = {}
        for msg in self._db.messages:
            names = {s.name for s in msg.signals}
            if msg.length != FRAME_LENGTH_BYTES or not {COUNTER_SIGNAL, CHECKSUM_SIGNAL} <= names:
                raise DbcError(f"{msg.name}: need 8 bytes with COUNTER and CHECKSUM signals")
            self._limits[msg.name] = {
                s.name: (float(s.minimum), float(s.maximum)) for s in msg.signals
                if s.name not in (COUNTER_SIGNAL, CHECKSUM_SIGNAL)
            }
        self._fast = {m.name: _fast_layout(m) if fast else None for m in self._db.messages}
        self._periods_s: dict[str, float] = {}
        for name, period in dict(periods_s or {}).items():
            if name not in self._by_name:
                raise DbcError(f"period override for unknown message {name!r}")
            if not (math.isfinite(period) and 0.001 <= period <= 10.0):
                raise DbcError(f"{name}: period {period!r} s outside [0.001, 10]")
            self._periods_s[name] = float(period)
        self.stats = CodecStats()

    def frame_id(self, name: str) -> int:
        """The arbitration id of message ``name``."""
        try:
            return self._by_name[name].frame_id
        except KeyError as exc:
            raise EncodeError(f"unknown message {name!r}") from exc

    def period_s(self, name: str) -> float:
        """The cycle time of message ``name`` in seconds: the override given to the codec, else
        the DBC's GenMsgCycleTime."""
        if name in self._periods_s:
            return self._periods_s[name]
        cycle_ms = self._by_name[name].cycle_time
        if not cycle_ms:
            raise DbcError(f"{name}: no GenMsgCycleTime")
        return cycle_ms / 1000.0

    def limits(self, name: str) -> Mapping[str, tuple[float, float]]:
        """Physical [min, max] of each data signal of ``name`` (counter/checksum excluded)."""
        return self._limits[name]

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def encode(self, name: str, signals: Mapping[str, float], counter: int) -> CanFrame:
        """Encode ``signals`` (physical units; missing ones are 0) into a full frame.

        Values are clamped to the DBC range; ``counter`` is taken mod 16; the checksum is filled.
        Raises EncodeError for an unknown message or signal or a non-finite value.
        """
        limits = self._limits.get(name)
        if limits is None:
            raise EncodeError(f"unknown message {name!r}")
        values: dict[str, float] = {}
        for sig, (lo, hi) in limits.items():
            value = float(signals.get(sig, 0.0))
            if not math.isfinite(value):
                raise EncodeError(f"{name}.{sig} is not finite: {value}")
            if value < lo or value > hi:
                self.stats.clamped_signals += 1
                value = lo if value < lo else hi
            values[sig] = value
        extra = set(signals) - set(limits)
        if extra:
            raise EncodeError(f"{name}: unknown signals {sorted(extra)}")
        values[COUNTER_SIGNAL] = counter % COUNTER_MODULO
        values[CHECKSUM_SIGNAL] = 0
        msg = self._by_name[name]
        layout = self._fast[name]
        if layout is not None:
            word = 0
            for f in layout:
                word |= (f.to_raw(values[f.name]) & f.mask) << f.shift
            data = bytearray(word.to_bytes(FRAME_LENGTH_BYTES, "little"))
        else:
            data = bytearray(msg.encode(values, scaling=True, padding=False, strict=False))
        data[7] = frame_checksum(msg.frame_id, data)
        self.stats.encoded += 1
        return CanFrame(msg.frame_id, bytes(data))

    def decode(self, arbitration_id: int, data: bytes) -> DecodedFrame:
        """Decode and verify one frame; never raises (bad frames are counted and invalid)."""
        msg = self._by_id.get(arbitration_id)
        if msg is None:
            self.stats.unknown_id += 1
            return DecodedFrame(False, arbitration_id, reason="unknown_id")
        if len(data) != FRAME_LENGTH_BYTES:
            self.stats.bad_length += 1
            return DecodedFrame(False, arbitration_id, msg.name, reason="bad_length")
        if data[7] != frame_checksum(arbitration_id, data):
            self.stats.bad_checksum += 1
            return DecodedFrame(False, arbitration_id, msg.name, counter=frame_counter(data),
                                reason="bad_checksum")
        layout = self._fast[msg.name]
        if layout is not None:
            word = int.from_bytes(data, "little")
            signals: dict[str, float] = {}
            counter = 0
            for f in layout:
                raw = (word >> f.shift) & f.mask
                if raw & f.sign_bit:
                    raw -= f.sign_bit << 1
                if f.name == COUNTER_SIGNAL:
                    counter = raw
                elif f.name != CHECKSUM_SIGNAL:
                    signals[f.name] = float(f.to_scaled(raw))
            self.stats.decoded += 1
            return DecodedFrame(True, arbitration_id, msg.name, signals, counter)
        try:
            raw = msg.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types; a bad frame is data, not a crash
            self.stats.decode_error += 1
            log.debug("decode error on 0x%x: %s", arbitration_id, exc)
            return DecodedFrame(False, arbitration_id, msg.name, reason="decode_error")
        counter = int(raw.pop(COUNTER_SIGNAL))
        raw.pop(CHECKSUM_SIGNAL, None)
        self.stats.decoded += 1
        return DecodedFrame(True, arbitration_id, msg.name,
                            {k: float(v) for k, v in raw.items()}, counter)
