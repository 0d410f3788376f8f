"""One safety mixin: sweeps each gate limit just inside and just outside (opendbc style).

A concrete test class supplies a subject (how to enable, command, and read one output frame)
and the numbers; the mixin does the rest. Steering here is in rad, CCW positive.
"""

from __future__ import annotations

import math

import pytest

MS = 1_000_000


class SafetyLimitsMixin:
    MAX_THROTTLE: float
    MAX_BRAKE: float
    MAX_STEER_RAD: float
    STEER_STEP_RAD: float
    THROTTLE_STEP: float
    WINDOW_S: float
    STEER_WINDOW_RAD: float
    THROTTLE_WINDOW_RISE: float
    CMD_TIMEOUT_S: float
    STOP_BRAKE: float
    FRAME_S: float = 0.02
    EPS: float = 0.01
    TOL: float = 2e-4  # wire quantisation

    # ---- supplied by the concrete class ---------------------------------------------------
    def make(self):
        raise NotImplementedError

    def enable(self, subj, now_ns: int) -> bool:
        raise NotImplementedError

    def command(self, subj, now_ns: int, throttle: float, brake: float, steer_rad: float) -> bool:
        raise NotImplementedError

    def output(self, subj, now_ns: int) -> tuple[float, float, float, bool]:
        """(throttle, brake, steer_rad, enable) of one output frame at ``now_ns``."""
        raise NotImplementedError

    def estop(self, subj, now_ns: int) -> None:
        raise NotImplementedError

    def reset_estop(self, subj, now_ns: int) -> bool:
        raise NotImplementedError

    def lose_liveliness(self, subj, now_ns: int) -> None:
        raise NotImplementedError

    # ---- helpers --------------------------------------------------------------------------
    def engaged(self):
        subj = self.make()
        assert self.enable(subj, 0)
        return subj, 0

    def settle(self, subj, now, throttle, brake, steer, frames=40):
        """Command the same values for ``frames`` nominal frames; returns (last output, now)."""
        out = None
        for _ in range(frames):
            now += int(self.FRAME_S * 1e9)
            self.command(subj, now, throttle, brake, steer)
            out = self.output(subj, now)
        return out, now

    def assert_stopped(self, out):
        throttle, brake, _, enable = out
        assert throttle == 0.0 and brake == pytest.approx(self.STOP_BRAKE, abs=self.TOL)
        assert not enable

    # ---- clamping -------------------------------------------------------------------------
    @pytest.mark.parametrize("side", [-1, 1])
    def test_throttle_clamp(self, side):
        subj, now = self.engaged()
        target = self.MAX_THROTTLE + side * self.EPS
        out, _ = self.settle(subj, now, target, 0.0, 0.0)
        assert out[0] == pytest.approx(min(target, self.MAX_THROTTLE), abs=self.TOL)

    @pytest.mark.parametrize("target, expected", [(-0.01, 0.0), (0.01, 0.01)])
    def test_pedals_never_negative(self, target, expected):
        subj, now = self.engaged()
        out, _ = self.settle(subj, now, target, target, 0.0)
        assert out[0] == pytest.approx(expected, abs=self.TOL)
        assert out[1] == pytest.approx(expected, abs=self.TOL)

    @pytest.mark.parametrize("side", [-1, 1])
    def test_brake_clamp(self, side):
        subj, now = self.engaged()
        target = self.MAX_BRAKE + side * self.EPS
        out, _ = self.settle(subj, now, 0.0, target, 0.0)
        assert out[1] == pytest.approx(min(target, self.MAX_BRAKE), abs=self.TOL)

    @pytest.mark.parametrize("sign", [-1, 1])
    @pytest.mark.parametrize("side", [-1, 1])
    def test_steer_clamp(self, sign, side):
        subj, now = self.engaged()
        target = sign * (self.MAX_STEER_RAD + side * self.EPS)
        out, _ = self.settle(subj, now, 0.0, 0.0, target)
        expected = sign * min(abs(target), self.MAX_STEER_RAD)
        assert out[2] == pytest.approx(expected, abs=self.TOL)

    # ---- per-frame rate limits ------------------------------------------------------------
    @pytest.mark.parametrize("sign", [-1, 1])
    @pytest.mark.parametrize("side", [-1, 1])
    def test_steer_step_per_frame(self, sign, side):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.0, 0.0, 0.0, frames=10)
        target = sign * (self.STEER_STEP_RAD + side * self.EPS)
        now += int(self.FRAME_S * 1e9)
        self.command(subj, now, 0.0, 0.0, target)
        out = self.output(subj, now)
        expected = target if side < 0 else sign * self.STEER_STEP_RAD
        assert out[2] == pytest.approx(expected, abs=self.TOL)

    @pytest.mark.parametrize("side", [-1, 1])
    def test_throttle_rise_per_frame(self, side):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.0, 0.0, 0.0, frames=10)
        target = self.THROTTLE_STEP + side * self.EPS
        now += int(self.FRAME_S * 1e9)
        self.command(subj, now, target, 0.0, 0.0)
        out = self.output(subj, now)
        assert out[0] == pytest.approx(min(target, self.THROTTLE_STEP), abs=self.TOL)

    def test_throttle_may_fall_at_once(self):
        subj, now = self.engaged()
        out, now = self.settle(subj, now, self.MAX_THROTTLE, 0.0, 0.0)
        assert out[0] == pytest.approx(self.MAX_THROTTLE, abs=self.TOL)
        now += int(self.FRAME_S * 1e9)
        self.command(subj, now, 0.0, 0.5, 0.0)
        assert self.output(subj, now)[0] == 0.0

    # ---- per-window rate limits: extra frames cannot beat the per-frame limit -------------
    def _burst(self, subj, now, throttle, steer, frames=20):
        out = None
        for _ in range(frames):
            now += MS  # 1 ms apart: far faster than nominal, all inside one window
            self.command(subj, now, throttle, 0.0, steer)
            out = self.output(subj, now)
        return out

    @pytest.mark.parametrize("side", [-1, 1])
    def test_steer_window(self, side):
        subj, now = self.engaged()
        start = -0.5 * self.STEER_WINDOW_RAD
        _, now = self.settle(subj, now, 0.0, 0.0, start)
        now += int(self.WINDOW_S * 1e9)  # this frame opens a new window
        self.command(subj, now, 0.0, 0.0, start)
        self.output(subj, now)
        target = start + self.STEER_WINDOW_RAD + side * self.EPS
        out = self._burst(subj, now, 0.0, target)
        expected = min(target, start + self.STEER_WINDOW_RAD)
        assert out[2] == pytest.approx(expected, abs=self.TOL)

    @pytest.mark.parametrize("side", [-1, 1])
    def test_throttle_window(self, side):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.0, 0.0, 0.0)
        now += int(self.WINDOW_S * 1e9)
        self.command(subj, now, 0.0, 0.0, 0.0)
        self.output(subj, now)
        target = self.THROTTLE_WINDOW_RISE + side * self.EPS
        out = self._burst(subj, now, target, 0.0)
        assert out[0] == pytest.approx(min(target, self.THROTTLE_WINDOW_RISE), abs=self.TOL)

    # ---- freshness, liveliness, non-finite input -----------------------------------------
    @pytest.mark.parametrize("side", [-1, 1])
    def test_stale_command_stops(self, side):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.3, 0.0, 0.1)
        later = now + int(self.CMD_TIMEOUT_S * 1e9) + side * MS
        out = self.output(subj, later)
        if side < 0:
            assert out[3] and out[0] > 0.0
        else:
            self.assert_stopped(out)

    def test_stop_latches_until_explicit_enable(self):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.3, 0.0, 0.0)
        now += int(self.CMD_TIMEOUT_S * 1e9) + MS
        self.assert_stopped(self.output(subj, now))
        out, now = self.settle(subj, now, 0.3, 0.0, 0.0, frames=5)  # fresh again: still stopped
        self.assert_stopped(out)
        assert self.enable(subj, now)
        out, now = self.settle(subj, now, 0.3, 0.0, 0.0, frames=10)
        assert out[3] and out[0] == pytest.approx(0.3, abs=self.TOL)

    def test_liveliness_lost_stops(self):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.3, 0.0, 0.0)
        self.lose_liveliness(subj, now)
        self.assert_stopped(self.output(subj, now + MS))

    @pytest.mark.parametrize("field", [0, 1, 2])
    @pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
    def test_non_finite_rejected_and_stops(self, field, bad):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.3, 0.0, 0.0)
        values = [0.3, 0.0, 0.0]
        values[field] = bad
        assert not self.command(subj, now + MS, *values)
        self.assert_stopped(self.output(subj, now + 2 * MS))

    def test_estop_latches(self):
        subj, now = self.engaged()
        _, now = self.settle(subj, now, 0.3, 0.0, 0.0)
        self.estop(subj, now)
        self.assert_stopped(self.output(subj, now + MS))
        assert not self.enable(subj, now + 2 * MS)
        out, now = self.settle(subj, now + 2 * MS, 0.3, 0.0, 0.0, frames=5)
        self.assert_stopped(out)
        assert self.reset_estop(subj, now)
        self.assert_stopped(self.output(subj, now + MS))  # reset alone does not re-engage
        assert self.enable(subj, now + 2 * MS)

    def test_disabled_by_default(self):
        subj = self.make()
        out, _ = self.settle(subj, 0, 0.5, 0.0, 0.2, frames=5)
        self.assert_stopped(out)
