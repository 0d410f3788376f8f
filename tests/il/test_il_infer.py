"""The fast inference path: every variant gives the eager outputs; input checks."""

import math

import numpy as np
import pytest
import torch

from icoil.hsa import entropy
from icoil.il.actions import DEFAULT_ACTION_TABLE
from icoil.il.errors import ILError, InvalidInputError
from icoil.il.infer import DEFAULT_VARIANT, VARIANTS, ILPolicy, softmax64
from icoil.il.model import load_checkpoint, save_checkpoint


@pytest.fixture
def checkpoint(tmp_path, small_net):
    return load_checkpoint(save_checkpoint(tmp_path / "m.pt", small_net, DEFAULT_ACTION_TABLE))


def test_all_variants_match_eager(checkpoint):
    rng = np.random.default_rng(0)
    bevs = rng.integers(0, 256, (12, 32, 32, 3), dtype=np.uint8)
    eager = ILPolicy(checkpoint, variant="eager")
    ref = eager.logits(bevs)
    with torch.no_grad():  # and eager equals the plain network on an NCHW float batch
        direct = checkpoint.net(torch.from_numpy(bevs).permute(0, 3, 1, 2).float()).numpy()
    # to float rounding: the memory layouts differ, and with numpy 2.4 / torch 2.13 the two
    # convolutions no longer sum in the same order (bit-equal before)
    np.testing.assert_allclose(ref, direct, rtol=0, atol=1e-6)
    assert DEFAULT_VARIANT in VARIANTS
    for variant in VARIANTS:
        pol = ILPolicy(checkpoint, variant=variant)
        np.testing.assert_allclose(pol.logits(bevs), ref, rtol=0, atol=1e-5, err_msg=variant)
        for bev, want in zip(bevs, ref):
            pred = pol.predict(bev)
            assert pred.action_index == int(np.argmax(want)), variant
            np.testing.assert_allclose(pred.probabilities, softmax64(want), atol=1e-6)
            assert pred.command == DEFAULT_ACTION_TABLE.decode(pred.action_index)


def test_prediction_probabilities_and_entropy(checkpoint):
    pred = ILPolicy(checkpoint).predict(np.full((32, 32, 3), 128, np.uint8))
    p = pred.probabilities
    assert p.dtype == np.float64 and p.shape == (11,) and math.isclose(p.sum(), 1.0, abs_tol=1e-12)
    assert 0.0 <= entropy(p) <= math.log(11)


def test_softmax64():
    p = softmax64(np.array([1000.0, 1000.0, -1000.0]))
    assert np.allclose(p, [0.5, 0.5, 0.0]) and np.all(np.isfinite(p))


def test_bad_input_is_a_clear_error(checkpoint):
    pol = ILPolicy(checkpoint)
    with pytest.raises(InvalidInputError):
        pol.predict(np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(InvalidInputError):
        pol.predict(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(InvalidInputError):
        pol.predict([[0]])
    assert pol.predict(np.zeros((32, 32, 3), np.uint8)[:, ::-1]).probabilities.shape == (11,)  # non-contiguous ok
    with pytest.raises(ILError):
        ILPolicy(checkpoint, variant="onnx")


def test_checkpoint_net_is_not_modified(checkpoint):
    before = {k: v.clone() for k, v in checkpoint.net.state_dict().items()}
    ILPolicy(checkpoint, variant="torchscript_channels_last")
    after = checkpoint.net.state_dict()
    assert all(torch.equal(before[k], after[k]) and after[k].is_contiguous() for k in before)


def test_onnxruntime_is_the_default_and_matches_eager_on_the_shipped_model():
    ck = load_checkpoint()  # the shipped 64 x 64 model
    ort_pol, eager = ILPolicy(ck), ILPolicy(ck, variant="eager")
    assert DEFAULT_VARIANT == "onnxruntime" and ort_pol.backend == "onnxruntime"  # no silent fallback
    rng = np.random.default_rng(3)
    bevs = rng.integers(0, 256, (32, *ck.config.input.hwc), dtype=np.uint8)
    bevs[:8] = bevs[:8] // 8 + 100  # smooth, low-contrast images too, near a real BEV's range
    states = None
    if ck.config.state_dim:  # goals within 2 m, speeds within the creep, both gears
        states = np.column_stack([rng.uniform(-2, 2, (32, 2)), np.cos(a := rng.uniform(-3, 3, 32)), np.sin(a),
                                  rng.uniform(-0.3, 0.3, 32), rng.choice([-1.0, 1.0], 32)]).astype(np.float32)
    ref = eager.logits(bevs, states)
    got = ort_pol.logits(bevs, states)
    assert got.dtype == np.float32 and got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    assert np.array_equal(got.argmax(axis=1), ref.argmax(axis=1))
    for i, (bev, want) in enumerate(zip(bevs[:4], ref[:4])):
        pred = ort_pol.predict(bev, None if states is None else states[i])
        np.testing.assert_allclose(pred.probabilities, softmax64(want), atol=1e-6)
        assert pred.action_index == int(np.argmax(want))
