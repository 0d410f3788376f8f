"""The network's shape and checkpoint round trip, and the clear errors for bad model files."""

import numpy as np
import pytest
import torch

from icoil.il.actions import DEFAULT_ACTION_TABLE, ActionTable
from icoil.il.errors import ILError, IncompatibleModelError, ModelNotFoundError
from icoil.il.model import (
    CHECKPOINT_FORMAT,
    ILNet,
    ILNetConfig,
    InputSpec,
    load_checkpoint,
    save_checkpoint,
)


def test_paper_architecture(small_net):
    convs = [m for m in small_net.features if isinstance(m, torch.nn.Conv2d)]
    pools = [m for m in small_net.features if isinstance(m, torch.nn.MaxPool2d)]
    relus = [m for m in small_net.features if isinstance(m, torch.nn.ReLU)]
    fcs = [m for m in small_net.head if isinstance(m, torch.nn.Linear)]
    assert len(convs) == len(pools) == len(relus) == 3 and len(fcs) == 4
    x = torch.rand(5, 3, 32, 32) * 255
    logits = small_net(x)
    assert logits.shape == (5, 11)
    p = small_net.probabilities(x)
    assert torch.allclose(p.sum(dim=1), torch.ones(5)) and torch.all(p >= 0)
    assert torch.allclose(p, torch.softmax(logits, dim=1))


def test_normalisation_is_inside_the_network(small_net):
    spec = small_net.config.input
    x = torch.full((1, 3, 32, 32), 255.0 * 0.4)
    normed = x * small_net.input_scale + small_net.input_shift
    assert torch.allclose(normed[0, 0], torch.zeros(32, 32), atol=1e-6)  # channel 0 at its mean
    assert spec.hwc == (32, 32, 3)


def test_checkpoint_round_trip_is_bit_exact(tmp_path, small_net):
    path = save_checkpoint(tmp_path / "m.pt", small_net, DEFAULT_ACTION_TABLE, {"epoch": 7, "note": "x"})
    ck = load_checkpoint(path)
    assert ck.config == small_net.config
    assert ck.action_table == DEFAULT_ACTION_TABLE
    assert ck.metadata == {"epoch": 7, "note": "x"}
    a, b = small_net.state_dict(), ck.net.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
    x = torch.rand(4, 3, 32, 32) * 255
    with torch.no_grad():
        assert torch.equal(small_net(x), ck.net(x))
    assert not ck.net.training


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(ModelNotFoundError, match="icoil train"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nope.pt")


def test_default_path_follows_env(tmp_path, monkeypatch):
    monkeypatch.setenv("ICOIL_IL_MODEL", str(tmp_path / "absent.pt"))
    with pytest.raises(ModelNotFoundError, match="absent.pt"):
        load_checkpoint()


def _payload(path):
    return torch.load(path, weights_only=True)


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda p: p.update(format="something-else"),
        lambda p: p.update(format_version=99),
        lambda p: p["state_dict"].pop("head.6.bias"),
        lambda p: p["net_config"].update(conv_channels=[4, 8, 16]),   # shapes no longer match
        lambda p: p["net_config"].update(unknown_field=1),
        lambda p: p.update(action_table={"steer_levels": [0.0]}),     # 3 classes vs 11 outputs
    ],
)
def test_incompatible_checkpoints_are_clear_errors(tmp_path, small_net, corrupt):
    path = save_checkpoint(tmp_path / "m.pt", small_net, DEFAULT_ACTION_TABLE)
    payload = _payload(path)
    corrupt(payload)
    torch.save(payload, path)
    with pytest.raises(IncompatibleModelError):
        load_checkpoint(path)


def test_foreign_files_are_incompatible(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(IncompatibleModelError):
        load_checkpoint(junk)
    state_only = tmp_path / "state.pt"
    torch.save({"w": torch.zeros(2)}, state_only)
    with pytest.raises(ValueError, match=CHECKPOINT_FORMAT):
        load_checkpoint(state_only)


def test_save_refuses_mismatched_table_and_bad_metadata(tmp_path, small_net):
    with pytest.raises(IncompatibleModelError):
        save_checkpoint(tmp_path / "m.pt", small_net, ActionTable(steer_levels=(0.0,)))
    with pytest.raises(ILError):
        save_checkpoint(tmp_path / "m.pt", small_net, DEFAULT_ACTION_TABLE, {"x": object()})
    assert not (tmp_path / "m.pt").exists()


def test_config_validation():
    with pytest.raises(ValueError):
        InputSpec(height_px=60, width_px=64)
    with pytest.raises(ValueError):
        ILNetConfig(conv_channels=(8, 8))
    cfg = ILNetConfig(input=InputSpec(height_px=96, width_px=96))
    assert ILNetConfig.from_dict(cfg.to_dict()) == cfg
    assert ILNet(cfg)(torch.zeros(1, 3, 96, 96)).shape == (1, 11)
    assert np.isfinite(ILNet(cfg)(torch.zeros(1, 3, 96, 96)).detach().numpy()).all()
