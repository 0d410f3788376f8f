"""HSA: entropy, hand-computed U_i and C_i, the switch direction, the guard, bad input."""

import math

import numpy as np
import pytest

from icoil.hsa import HSAConfig, HybridScenarioAnalyzer, Mode, entropy, frame_complexity

M = 11
UNIFORM = np.full(M, 1.0 / M)
ONE_HOT = np.eye(M)[3]


def test_entropy_uniform_one_hot_and_hand_case():
    assert entropy(UNIFORM) == pytest.approx(math.log(M), abs=1e-12)
    assert entropy(ONE_HOT) == 0.0  # 0 ln 0 := 0, no NaN
    assert entropy([0.5, 0.5]) == pytest.approx(math.log(2))
    # -(0.7 ln 0.7 + 0.2 ln 0.2 + 0.1 ln 0.1), by hand: 0.249672 + 0.321888 + 0.230259
    assert entropy([0.7, 0.2, 0.1]) == pytest.approx(0.8018185525, abs=1e-9)
    assert entropy([0.7, 0.0, 0.2, 0.1, 0.0]) == pytest.approx(0.8018185525, abs=1e-9)


# M = 4, T = 3, H = 2, N_a = 1, D_0 fixed at 0.5 m, L = 1 m, the paper's unnormalised C.
HAND = HSAConfig(num_classes=4, window_frames=3, horizon_steps=2, action_dim=1, lambda_=0.01, guard_frames=2,
                 d0_mode="fixed", danger_distance_m=0.5, distance_scale_m=1.0,
                 complexity_normalisation="none", initial_mode=Mode.CO)


def test_frame_complexity_by_hand():
    assert frame_complexity([], HAND) == pytest.approx(2.0 ** 3.5)           # [2 (1 + 0)]^3.5
    assert frame_complexity([0.5], HAND) == pytest.approx(128.0)             # [2 (1 + e^0)]^3.5 = 4^3.5
    assert frame_complexity([1.5, 0.5], HAND) == pytest.approx((2 * (2 + math.exp(-1))) ** 3.5)
    assert frame_complexity([1.5, 0.5], HAND) == pytest.approx(231.1338421926, rel=1e-10)
    # |D_0 - D|: an obstacle closer than D_0 counts like one as far beyond it
    assert frame_complexity([0.2], HAND) == pytest.approx(frame_complexity([0.8], HAND))


def test_hand_computed_sequence():
    hsa = HybridScenarioAnalyzer(HAND)
    frames = [([0.5, 0.5, 0, 0], [0.5]), ([1.0, 0, 0, 0], []), ([0.25] * 4, [1.5, 0.5]), ([0.7, 0.2, 0.1, 0], [0.5])]
    states = [hsa.update(p, d) for p, d in frames]
    omegas = [math.log(2), 0.0, math.log(4), 0.8018185525433372]
    cs = [128.0, 2 ** 3.5, (2 * (2 + math.exp(-1))) ** 3.5, 128.0]
    for i, s in enumerate(states):
        assert s.frame_index == i
        assert s.omega == pytest.approx(omegas[i], abs=1e-12)
        assert s.frame_complexity == pytest.approx(cs[i], rel=1e-12)
        window = slice(max(0, i - 2), i + 1)  # the last T = 3 frames (fewer at the start)
        assert s.uncertainty == pytest.approx(np.mean(omegas[window]), rel=1e-12)
        assert s.complexity == pytest.approx(np.mean(cs[window]), rel=1e-12)
        assert s.ratio == pytest.approx(s.uncertainty / s.complexity, rel=1e-12)
        assert s.lambda_ == 0.01
    assert states[3].uncertainty == pytest.approx(0.729370971221076, rel=1e-12)
    assert states[2].complexity == pytest.approx(123.4825168972, rel=1e-10)
    # ratio vs lambda: 0.693/128 = 0.0054 <= 0.01 -> IL at frame 0; then the guard holds 2 frames
    assert [s.mode for s in states] == [Mode.IL, Mode.IL, Mode.IL, Mode.IL]
    assert [s.switched for s in states] == [True, False, False, False]
    assert [s.guard_frames_left for s in states] == [2, 1, 0, 0]
    # frame 3: ratio 0.7294/123.48... -> U/C = 0.0059 <= 0.01, stays IL


def _run(hsa, n, probs, distances):
    return [hsa.update(probs, distances) for _ in range(n)]


def test_high_uncertainty_switches_to_co():
    hsa = HybridScenarioAnalyzer(HSAConfig(initial_mode=Mode.IL, lambda_=0.5, window_frames=5))
    assert all(s.mode is Mode.IL for s in _run(hsa, 10, ONE_HOT, [1.0]))  # confident: ratio 0
    states = _run(hsa, 10, UNIFORM, [1.0])  # IL unsure: U -> ln 11 = 2.40, C ~ 1.2
    assert states[-1].mode is Mode.CO and states[-1].ratio > 0.5
    first = next(s for s in states if s.switched)
    assert first.mode is Mode.CO and first.ratio > first.lambda_


def test_high_complexity_switches_to_il():
    cfg = HSAConfig(initial_mode=Mode.CO, lambda_=0.5, window_frames=5, danger_distance_m=0.3)
    hsa = HybridScenarioAnalyzer(cfg)
    unsure = np.array([0.6, 0.1, 0.1, 0.1, 0.1])  # U = 1.23 nats throughout
    assert all(s.mode is Mode.CO for s in _run(hsa, 10, unsure, [5.0, 6.0]))  # far obstacles: C ~ 1
    states = _run(hsa, 10, unsure, [0.3] * 5)  # five obstacles at the danger distance: C = 3.5^3.5
    assert states[-1].mode is Mode.IL and states[-1].complexity > 50
    first = next(s for s in states if s.switched)
    assert first.ratio <= first.lambda_


def test_guard_blocks_switching_for_20_frames():
    hsa = HybridScenarioAnalyzer(HSAConfig(initial_mode=Mode.CO, lambda_=0.1, window_frames=1, guard_frames=20))
    s = hsa.update(ONE_HOT, [])
    assert s.switched and s.mode is Mode.IL and s.guard_frames_left == 20
    lefts = []
    for _ in range(20):  # IL now very unsure: CO wanted every frame, but the guard runs
        s = hsa.update(UNIFORM, [])
        assert s.mode is Mode.IL and not s.switched and s.ratio > 0.1
        lefts.append(s.guard_frames_left)
    assert lefts == list(range(19, -1, -1))
    s = hsa.update(UNIFORM, [])  # the 21st frame after the switch
    assert s.switched and s.mode is Mode.CO and s.guard_frames_left == 20


def test_no_guard_and_no_spurious_switch():
    hsa = HybridScenarioAnalyzer(HSAConfig(initial_mode=Mode.CO, lambda_=0.1, window_frames=1, guard_frames=0))
    modes = [hsa.update(p, []).mode for p in (ONE_HOT, UNIFORM, ONE_HOT, ONE_HOT)]
    assert modes == [Mode.IL, Mode.CO, Mode.IL, Mode.IL]
    assert hsa.update(ONE_HOT, []).switched is False


def test_normalisation_gives_the_same_decisions():
    rng = np.random.default_rng(4)
    base = dict(window_frames=8, horizon_steps=20, action_dim=2, guard_frames=3)
    norm = HSAConfig(lambda_=0.3, complexity_normalisation="obstacle_free", **base)
    raw = HSAConfig(lambda_=0.3 / norm.complexity_reference, complexity_normalisation="none", **base)
    assert norm.complexity_reference == pytest.approx(40.0 ** 3.5)
    a, b = HybridScenarioAnalyzer(norm), HybridScenarioAnalyzer(raw)
    for _ in range(200):
        p = rng.dirichlet(np.full(M, rng.uniform(0.05, 3.0)))
        d = rng.uniform(0.0, 3.0, size=rng.integers(0, 6))
        sa, sb = a.update(p, d), b.update(p, d)
        assert sa.mode is sb.mode and sa.uncertainty == sb.uncertainty
        assert sa.complexity == pytest.approx(sb.complexity / norm.complexity_reference, rel=1e-12)
    assert frame_complexity([], norm) == pytest.approx(1.0)


def test_d0_min_mode_and_distance_scale():
    cfg = HSAConfig(d0_mode="min", horizon_steps=1, action_dim=1, complexity_normalisation="none")
    # D_0 = 0.4 (closest): 1 + e^0 + e^-0.6
    assert frame_complexity([1.0, 0.4], cfg) == pytest.approx((2 + math.exp(-0.6)) ** 3.5)
    scaled = HSAConfig(horizon_steps=1, action_dim=1, complexity_normalisation="none",
                       danger_distance_m=0.3, distance_scale_m=0.1)
    assert frame_complexity([0.4], scaled) == pytest.approx((1 + math.exp(-1.0)) ** 3.5)


def test_bad_input_never_raises_and_leans_to_co():
    hsa = HybridScenarioAnalyzer(HSAConfig(initial_mode=Mode.IL, lambda_=0.5, window_frames=1, guard_frames=0))
    for bad in ([np.nan] * M, [-0.5] + [1.5 / (M - 1)] * (M - 1), [0.05] * M, [], [0.5, 0.5]):
        s = hsa.update(bad, [0.5])
        assert s.omega == pytest.approx(math.log(M))
    assert hsa.invalid_probability_frames == 5 and hsa.mode is Mode.CO
    s = hsa.update(ONE_HOT, [np.inf, -1.0, np.nan, 0.3])
    assert hsa.dropped_distances == 3
    assert s.frame_complexity == pytest.approx(frame_complexity([0.3], hsa.config))
    assert hsa.update(ONE_HOT, None).frame_complexity == pytest.approx(1.0)


def test_reset_and_config_validation():
    hsa = HybridScenarioAnalyzer(HSAConfig(initial_mode="il"))
    hsa.update(UNIFORM, [])
    hsa.reset()
    s = hsa.update(ONE_HOT, [])
    assert s.frame_index == 0 and s.uncertainty == 0.0
    for bad in (dict(window_frames=0), dict(guard_frames=-1), dict(lambda_=math.nan), dict(d0_mode="max"),
                dict(complexity_normalisation="log"), dict(distance_scale_m=0.0)):
        with pytest.raises(ValueError):
            HSAConfig(**bad)
