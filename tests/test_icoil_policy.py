"""iCOIL: HSA picks IL or CO per the paper's Eq. (1); both run every frame; the guard holds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from keyspace import msgs
from icoil.co.controller import ParkingTask
from icoil.co.geometry import Box, LotBounds, Pose2D
from icoil.controller_node import Frame
from icoil.hsa import HSAConfig, Mode
from icoil.icoil_policy import ICOILPolicy, load_hsa_config, obstacle_distances
from .helpers import tiny_il_checkpoint

TASK = ParkingTask(goal=Pose2D(x=0.25, y=-0.67, yaw=math.pi / 2), lot=LotBounds())
BOXES = [Box(x=-0.25, y=-0.42, yaw=math.pi / 2, length_m=0.46, width_m=0.29, kind="parked_car", id="1"),
         Box(x=0.75, y=-0.42, yaw=math.pi / 2, length_m=0.46, width_m=0.29, kind="parked_car", id="2")]


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return tiny_il_checkpoint(tmp_path_factory.mktemp("il") / "m.pt")


def frames(n):
    rng = np.random.default_rng(0)
    for i in range(n):
        stamp = (i + 1) * 50_000_000
        bev = msgs.image(rng.integers(0, 255, (160, 160, 3), dtype=np.uint8), stamp, "base_link")
        yield Frame(stamp_ns=stamp, ego=(-1.2, 0.9, 0.0, 0.0, None), boxes=BOXES, task=TASK, bev=bev)


def run(model_path, lam, n=30, initial=Mode.CO):
    pol = ICOILPolicy(model_path, hsa=HSAConfig(lambda_=lam, initial_mode=initial, window_frames=5))
    out = []
    for f in frames(n):
        d = pol.decide(f)
        il = pol.il.decide(f)  # the same IL decision again (deterministic): what IL alone would do
        out.append((d, il))
    return out


def test_low_uncertainty_ratio_goes_to_il_high_to_co(model_path):
    # lambda huge: U/C <= lambda always -> IL after the guard; lambda 0: U > 0 -> CO throughout
    to_il = run(model_path, lam=1e9)
    modes = [d.mode for d, _ in to_il]
    assert all(m == 0 for m in modes)  # started in CO, switched to IL on the first frame
    assert to_il[0][0].guard_frames_left == 20
    for d, il in to_il:
        assert (d.command.throttle, d.command.steer, d.command.reverse) == (il.command.throttle, il.command.steer,
                                                                            il.command.reverse)
    stay_co = run(model_path, lam=0.0)
    assert all(d.mode == 1 for d, _ in stay_co)
    assert all(d.il_time_s > 0 and d.co_time_s > 0 for d, _ in stay_co)  # both modes ran every frame


def test_guard_holds_after_a_switch(model_path):
    out = run(model_path, lam=1e9, initial=Mode.IL)
    guards = [d.guard_frames_left for d, _ in out]
    assert all(g == 0 for g in guards)  # IL from the start: no switch, no guard
    pol = ICOILPolicy(model_path, hsa=HSAConfig(lambda_=1e9, initial_mode=Mode.CO, window_frames=5,
                                                guard_frames=20))
    seen = [pol.decide(f) for f in frames(30)]
    k = [d.mode for d in seen].index(0)
    assert seen[k].guard_frames_left == 20
    assert [d.guard_frames_left for d in seen[k:k + 21]] == list(range(20, -1, -1))


def test_status_fields_carry_hsa(model_path):
    d, _ = run(model_path, lam=0.05, n=3)[-1]
    assert d.uncertainty > 0 and d.complexity >= 1.0 and d.ratio == pytest.approx(d.uncertainty / d.complexity)
    assert d.lambda_threshold == 0.05 and 0 <= d.entropy <= math.log(11) + 1e-9


def test_obstacle_distances_and_config(tmp_path):
    f = next(frames(1))
    d = obstacle_distances(f)
    assert d.shape == (2,) and np.all(d > 1.0)
    cfg = tmp_path / "h.toml"
    cfg.write_text("[hsa]\nlambda_ = 0.3\nwindow_frames = 7\n")
    c = load_hsa_config(cfg)
    assert (c.lambda_, c.window_frames) == (0.3, 7)
    cfg.write_text("[hsa]\nlamda = 0.3\n")
    with pytest.raises(ValueError):
        load_hsa_config(cfg)
