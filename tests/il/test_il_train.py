"""Training: a few steps lower the loss; outputs (checkpoints, curves, confusion) are written."""

import json

import numpy as np
import pytest
import torch
from torch import nn

from icoil.il.cli import train_main
from icoil.il.dataset import BevDataset, load_dataset
from icoil.il.errors import DatasetError
from icoil.il.model import ILNet, ILNetConfig, InputSpec, load_checkpoint
from icoil.il.train import TrainConfig, measure_normalisation, split_episodes, train

FAST = TrainConfig(epochs=4, batch_size=16, learning_rate=3e-3, progress=False,
                   conv_channels=(4, 8, 8), fc_features=(32, 16, 16))


def test_a_few_steps_lower_the_loss(synthetic_dataset):
    d = load_dataset(synthetic_dataset)
    torch.manual_seed(0)
    mean, std = measure_normalisation(d.bev)
    net = ILNet(ILNetConfig(input=InputSpec(height_px=16, width_px=16, mean=mean, std=std),
                            conv_channels=(4, 8, 8), fc_features=(32, 16, 16)))
    x, _, y = BevDataset(d).__getitems__(list(range(len(d))))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(nn.functional.cross_entropy(net(x), y))
    for _ in range(30):
        loss = nn.functional.cross_entropy(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(nn.functional.cross_entropy(net(x), y))
    assert after < 0.7 * before, (before, after)


def test_train_writes_everything_and_is_seeded(synthetic_dataset, tmp_path):
    r = train(synthetic_dataset, tmp_path / "a", FAST)
    h = r.history
    assert len(h["train_loss"]) == 4 and h["train_loss"][-1] < h["train_loss"][0]
    for name in ("best.pt", "last.pt", "curves.png", "confusion.png", "confusion.npy", "history.json", "split.json"):
        assert (tmp_path / "a" / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "a" / "history.json").read_text()) == h
    ck = load_checkpoint(r.best_path)
    assert ck.metadata["epoch"] == r.best_epoch and ck.metadata["val_accuracy"] == r.best_val_accuracy
    assert r.best_val_accuracy == max(h["val_accuracy"])
    # confusion: the held-out samples, with the best model's accuracy on the diagonal
    n_val = ck.metadata["num_val"]
    assert r.confusion.shape == (11, 11) and r.confusion.sum() == n_val
    assert np.trace(r.confusion) / n_val == pytest.approx(r.best_val_accuracy)
    assert np.array_equal(np.load(tmp_path / "a" / "confusion.npy"), r.confusion)
    assert r.device in ("cpu", "cuda:0", "cuda")
    # same seed, same result
    r2 = train(synthetic_dataset, tmp_path / "b", FAST)
    assert r2.history == h


def test_split_holds_out_whole_episodes(synthetic_dataset):
    d = load_dataset(synthetic_dataset)
    tr, va = split_episodes(d, 0.25, seed=0)
    assert len(tr) + len(va) == len(d) and not set(tr) & set(va)
    ep = lambda idx: {(int(d.level[i]), int(d.seed[i])) for i in idx}  # noqa: E731
    assert ep(tr).isdisjoint(ep(va)) and len(ep(va)) == 1


def test_cli(synthetic_dataset, tmp_path, capsys):
    rc = train_main([str(synthetic_dataset), "--out", str(tmp_path / "o"), "--epochs", "1", "--no-progress",
                     "--conv-channels", "4,8,8", "--fc-features", "16,16,16"])
    assert rc == 0 and (tmp_path / "o" / "best.pt").exists()
    assert "validation accuracy" in capsys.readouterr().out
    assert train_main([str(tmp_path / "absent"), "--out", str(tmp_path / "o2")]) == 2
    assert "no dataset card" in capsys.readouterr().err


def test_tiny_dataset_is_refused(tmp_path):
    from .il_synthetic import write_synthetic

    path = write_synthetic(tmp_path / "one", episodes=1, per_episode=1)
    with pytest.raises(DatasetError):
        train(path, tmp_path / "o", FAST)
