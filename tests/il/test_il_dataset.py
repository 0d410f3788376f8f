"""The dataset format: write, read back, card contents, torch Dataset, and bad input."""

import json

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from .il_synthetic import SIZE_PX, write_synthetic
from icoil.il.actions import DEFAULT_ACTION_TABLE
from icoil.il.dataset import (
    FIELDS,
    BevDataset,
    DatasetWriter,
    build_card,
    load_dataset,
    read_card,
)
from icoil.il.errors import DatasetError, DatasetNotFoundError
from icoil.il.state import STATE_FEATURES


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    bevs = rng.integers(0, 256, (7, 8, 8, 3), dtype=np.uint8)
    states = rng.normal(0, 1, (7, len(STATE_FEATURES))).astype(np.float32)
    with DatasetWriter(tmp_path / "d", action_table=DEFAULT_ACTION_TABLE, bev_shape=(8, 8, 3), shard_size=3) as w:
        for i in range(7):
            w.add(bevs[i], action=i, direction=1 if i < 5 else -1, seed=40 + i // 3, level="hard", frame=i,
                  state=states[i])
    d = load_dataset(tmp_path / "d")
    assert len(d) == 7 and np.array_equal(d.bev, bevs) and np.array_equal(d.state, states)
    assert d.state_features == STATE_FEATURES
    assert d.action.tolist() == list(range(7)) and d.frame.tolist() == list(range(7))
    assert d.direction.tolist() == [1] * 5 + [-1] * 2
    for k, dtype in FIELDS.items():
        assert getattr(d, k).dtype == dtype
    card = d.card
    assert card["shards"] == ["shard_00000.npz", "shard_00001.npz", "shard_00002.npz"]
    assert card["num_samples"] == 7 and card["samples_forward"] == 5 and card["samples_reverse"] == 2
    assert card["samples_per_class"] == [1] * 7 + [0] * 4
    assert card["samples_per_level"] == {"easy": 0, "normal": 0, "hard": 7}
    assert card["seeds"] == [40, 41, 42] and card["episodes"] == 3
    assert card["bev_shape"] == [8, 8, 3]
    assert d.action_table == DEFAULT_ACTION_TABLE
    assert read_card(tmp_path / "d") == json.loads((tmp_path / "d" / "card.json").read_text())


def test_card_builder_is_pure():
    card = build_card(action=np.array([0, 0, 3], np.int16), direction=np.array([1, 1, -1], np.int8),
                      seed=np.array([5, 5, 6], np.int32), level=np.array([0, 0, 1], np.int8),
                      bev_shape=(4, 4, 3), action_table=DEFAULT_ACTION_TABLE, shards=["a.npz"])
    assert card["samples_per_class"][:4] == [2, 0, 0, 1] and card["episodes"] == 2
    assert card["samples_per_level"] == {"easy": 2, "normal": 1, "hard": 0}


def test_writer_rejects_bad_samples(tmp_path):
    w = DatasetWriter(tmp_path / "d", action_table=DEFAULT_ACTION_TABLE, bev_shape=(8, 8, 3), state_features=())
    good = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(DatasetError):
        w.add(good.astype(np.float32), action=0, direction=1, seed=0, level=0, frame=0)
    with pytest.raises(DatasetError):
        w.add(np.zeros((8, 9, 3), np.uint8), action=0, direction=1, seed=0, level=0, frame=0)
    with pytest.raises(DatasetError):
        w.add(good, action=11, direction=1, seed=0, level=0, frame=0)
    with pytest.raises(DatasetError):
        w.add(good, action=0, direction=0, seed=0, level=0, frame=0)
    with pytest.raises(ValueError):
        w.add(good, action=0, direction=1, seed=0, level="extreme", frame=0)
    w.add(good, action=0, direction=1, seed=0, level=0, frame=0)
    w.close()
    with pytest.raises(DatasetError):
        DatasetWriter(tmp_path / "d", action_table=DEFAULT_ACTION_TABLE)  # never overwrite a dataset


def test_missing_and_corrupt_datasets(tmp_path):
    with pytest.raises(DatasetNotFoundError):
        load_dataset(tmp_path / "absent")
    path = write_synthetic(tmp_path / "ds", episodes=1, per_episode=10, shard_size=5)
    (path / "shard_00001.npz").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="shard_00001"):
        load_dataset(path)
    card = json.loads((path / "card.json").read_text())
    card["format_version"] = 42
    (path / "card.json").write_text(json.dumps(card))
    with pytest.raises(DatasetError):
        read_card(path)


def test_torch_dataset_items_and_batches(synthetic_dataset):
    d = load_dataset(synthetic_dataset)
    ds = BevDataset(d, np.array([3, 1, 4]))
    assert len(ds) == 3
    x, s, y = ds[0]
    assert x.shape == (3, SIZE_PX, SIZE_PX) and x.dtype == torch.float32 and y.dtype == torch.int64
    assert torch.equal(x, torch.from_numpy(d.bev[3]).permute(2, 0, 1).float()) and int(y) == d.action[3]
    assert torch.equal(s, torch.from_numpy(d.state[3]))
    loader = DataLoader(ds, batch_size=2, collate_fn=lambda b: b)
    xb, sb, yb = next(iter(loader))
    assert xb.shape == (2, 3, SIZE_PX, SIZE_PX) and yb.tolist() == [int(d.action[3]), int(d.action[1])]
    assert torch.equal(xb[1], ds[1][0]) and torch.equal(sb[0], s)
