"""The safety mixin run against the gate alone, the whole bridge core (through CAN
encode/decode), and a gate with other numbers (the mixin takes its numbers from the class)."""

from __future__ import annotations

from tests.vehicle_bridge.safety_common import SafetyLimitsMixin
from vehicle_bridge import BridgeConfig, BridgeCore, DriveCommand, GateConfig, SafetyGate

DEFAULT = GateConfig()


def _numbers(cfg: GateConfig) -> dict:
    return dict(MAX_THROTTLE=cfg.max_throttle, MAX_BRAKE=cfg.max_brake,
                MAX_STEER_RAD=cfg.max_steer_rad, STEER_STEP_RAD=cfg.max_steer_step_rad,
                THROTTLE_STEP=cfg.max_throttle_step, WINDOW_S=cfg.window_s,
                STEER_WINDOW_RAD=cfg.max_steer_window_rad,
                THROTTLE_WINDOW_RISE=cfg.max_throttle_window_rise,
                CMD_TIMEOUT_S=cfg.cmd_timeout_s, STOP_BRAKE=cfg.stop_brake)


class GateSubjectMixin(SafetyLimitsMixin):
    CONFIG = DEFAULT

    def make(self):
        return SafetyGate(self.CONFIG)

    def enable(self, subj, now_ns):
        return subj.on_enable(now_ns, True)

    def command(self, subj, now_ns, throttle, brake, steer_rad):
        return subj.on_command(now_ns, DriveCommand(throttle, brake, steer_rad))

    def output(self, subj, now_ns):
        out = subj.step(now_ns)
        return out.throttle, out.brake, out.steer_rad, out.enable

    def estop(self, subj, now_ns):
        subj.on_estop(now_ns)

    def reset_estop(self, subj, now_ns):
        return subj.reset_estop(now_ns)

    def lose_liveliness(self, subj, now_ns):
        subj.on_liveliness(now_ns, False)


class TestSafetyGate(GateSubjectMixin):
    locals().update(_numbers(DEFAULT))


FAST = GateConfig(max_throttle=0.8, max_brake=0.9, stop_brake=0.9, max_steer_rad=0.4,
                  max_steer_step_rad=0.05, max_throttle_step=0.05, window_s=0.2,
                  max_steer_window_rad=0.3, max_throttle_window_rise=0.3, cmd_timeout_s=0.05)


class TestSafetyGateOtherNumbers(GateSubjectMixin):
    CONFIG = FAST
    locals().update(_numbers(FAST))


class TestBridgeCoreOverCan(SafetyLimitsMixin):
    """Commands in CARLA convention in, the DRIVE_CMD frame decoded out."""

    locals().update(_numbers(DEFAULT))

    def make(self):
        return BridgeCore(BridgeConfig(monitored=()))

    def enable(self, subj, now_ns):
        return subj.on_enable(now_ns, True)

    def command(self, subj, now_ns, throttle, brake, steer_rad):
        return subj.on_command(now_ns, throttle, -steer_rad / subj.config.max_steer_rad, brake)

    def output(self, subj, now_ns):
        decoded = subj.codec.decode(*subj.drive_frame(now_ns))
        assert decoded.valid
        s = decoded.signals
        return s["THROTTLE"], s["BRAKE"], s["STEER_ANGLE_CMD"], s["ENABLE"] > 0.5

    def estop(self, subj, now_ns):
        subj.on_estop(now_ns)

    def reset_estop(self, subj, now_ns):
        return subj.reset_estop(now_ns)

    def lose_liveliness(self, subj, now_ns):
        subj.on_liveliness(now_ns, False)
