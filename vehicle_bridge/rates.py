"""CAN rate profiles and the safety timeouts derived from them.

The DBC's GenMsgCycleTime is the nominal rate of each frame (docs/can.md). A profile replaces
some periods; every rule that depends on a frame period follows the chosen periods, so the
rules stay what they are per second, not per frame:

| rule | derived as | nominal (DBC) | hil |
|---|---|---|---|
| gate steer change per DRIVE_CMD | servo rate 4.0 rad/s x DRIVE_CMD period | 0.08 rad | 0.2 rad |
| gate throttle rise per DRIVE_CMD | 5.0 /s x DRIVE_CMD period | 0.1 | 0.25 |
| gate window limits (0.1 s) | unchanged (per second already) | 0.5 rad, 0.6 | same |
| gate stale command | unchanged: the controller's rate, not the bus's | 0.08 s | 0.08 s |
| ECU stale DRIVE_CMD | max(0.1 s, 2.5 x DRIVE_CMD period) | 0.1 s | 0.125 s |
| ECU heartbeat lost | 5 x CTRL_HEARTBEAT period | 0.25 s | 0.5 s |
| RX timeout (both ends) | max(10 x period, 0.1 s) (rx.py) | 0.2 s / 1 s | 0.5 s / 10 s |
| ECU plant step | nominal 5 ms; profile: DRIVE_CMD period, plus a step on each command | 5 ms | 50 ms |

``timeout_scale`` (>= 1, software-emulated VMs only) then multiplies every timeout: the gate's
stale command and engage grace, the ECU's command and heartbeat timeouts, the RX timeouts.
The bridge and the ECU must run the same profile (``--can-rates``) or the RX timeouts fire.
"""

from __future__ import annotations

from dataclasses import replace
from types import MappingProxyType
from typing import Mapping

from .bridge import BridgeConfig
from .codec import CanCodec
from .ecu import EcuConfig
from .errors import ConfigError

SERVO_RATE_RADPS = 4.0          # the steering servo's rate: per-frame steer limit = this x period
THROTTLE_RISE_PER_S = 5.0       # per-frame throttle rise = this x period
ECU_CMD_TIMEOUT_MIN_S = 0.1     # PACMod
ECU_CMD_TIMEOUT_PERIODS = 2.5
ECU_HEARTBEAT_PERIODS = 5.0

PROFILES: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "nominal": MappingProxyType({}),
    # HIL inside a software-emulated VM: the drive command at the controller's 20 Hz, feedback
    # at 20 Hz, battery and faults at 1 Hz (72 frames/s instead of 190).
    "hil": MappingProxyType({"DRIVE_CMD": 0.05, "CTRL_HEARTBEAT": 0.1, "VEHICLE_STATUS": 0.05,
                             "WHEEL_ODOM": 0.05, "BATTERY": 1.0, "FAULTS": 1.0}),
})


def profile_periods(profile: str) -> tuple[tuple[str, float], ...]:
    """The period overrides (s) of ``profile`` as a config field value."""
    try:
        return tuple(sorted(PROFILES[profile].items()))
    except KeyError as exc:
        raise ConfigError(f"unknown CAN rate profile {profile!r} (known: {sorted(PROFILES)})") from exc


def _periods(profile: str) -> tuple[tuple[tuple[str, float], ...], CanCodec]:
    periods = profile_periods(profile)
    return periods, CanCodec(periods_s=dict(periods))


def _check_scale(scale: float) -> None:
    if not scale >= 1.0:
        raise ConfigError("--timeout-scale must be >= 1")


def bridge_config(profile: str = "nominal", timeout_scale: float = 1.0, **kw) -> BridgeConfig:
    """BridgeConfig for a rate profile: per-frame gate limits from the DRIVE_CMD period, then
    the stale-command, RX and engage timeouts multiplied by ``timeout_scale``."""
    _check_scale(timeout_scale)
    periods, codec = _periods(profile)
    base = BridgeConfig(periods_s=periods, drive_on_command=bool(periods), **kw)
    drive_s = codec.period_s("DRIVE_CMD")
    gate = replace(base.gate, max_steer_step_rad=SERVO_RATE_RADPS * drive_s,
                   max_throttle_step=THROTTLE_RISE_PER_S * drive_s)
    if timeout_scale == 1.0:
        return replace(base, gate=gate)
    return replace(base, gate=replace(gate, cmd_timeout_s=gate.cmd_timeout_s * timeout_scale),
                   rx=replace(base.rx, timeout_min_s=base.rx.timeout_min_s * timeout_scale,
                              timeout_period_factor=base.rx.timeout_period_factor * timeout_scale),
                   car_engage_grace_s=base.car_engage_grace_s * timeout_scale)


def ecu_config(profile: str = "nominal", timeout_scale: float = 1.0) -> EcuConfig:
    """EcuConfig for a rate profile (command and heartbeat timeouts from the periods), then
    every timeout multiplied by ``timeout_scale`` (and a 20 ms plant step when scaled)."""
    _check_scale(timeout_scale)
    periods, codec = _periods(profile)
    base = EcuConfig(periods_s=periods)
    drive_s, hb_s = codec.period_s("DRIVE_CMD"), codec.period_s("CTRL_HEARTBEAT")
    cmd_s = max(ECU_CMD_TIMEOUT_MIN_S, ECU_CMD_TIMEOUT_PERIODS * drive_s) * timeout_scale
    safety = replace(base.safety, cmd_timeout_s=cmd_s,
                     heartbeat_timeout_s=ECU_HEARTBEAT_PERIODS * hb_s * timeout_scale)
    step_s = base.plant_step_s
    if periods:
        step_s = min(0.05, drive_s)
    elif timeout_scale > 1.0:
        step_s = 0.02
    cfg = replace(base, safety=safety, plant_step_s=step_s, tick_on_command=bool(periods),
                  feedback_on_state=bool(periods))
    if timeout_scale == 1.0:
        return cfg
    return replace(cfg, rx=replace(base.rx, timeout_min_s=base.rx.timeout_min_s * timeout_scale,
                                   timeout_period_factor=base.rx.timeout_period_factor * timeout_scale))
