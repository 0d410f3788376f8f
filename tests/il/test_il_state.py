"""IL's state vector beside the BEV: its geometry, the gear memory, and that training uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from icoil.il.actions import DEFAULT_ACTION_TABLE
from icoil.il.dataset import DatasetWriter
from icoil.il.infer import ILPolicy
from icoil.il.model import load_checkpoint, save_checkpoint
from icoil.il.state import STATE_FEATURES, GearMemory, il_state
from icoil.il.train import TrainConfig, train
from .il_synthetic import SIZE_PX


def test_goal_in_the_ego_frame():
    # ego at (1, 1) facing +y; the goal 0.5 m further along +y, facing -x: ahead, turned left 90 deg
    s = il_state(1.0, 1.0, math.pi / 2, -0.2, 1.0, 1.5, math.pi, -1)
    assert s.dtype == np.float32 and s.shape == (len(STATE_FEATURES),)
    assert s[0] == pytest.approx(0.5, abs=1e-6) and s[1] == pytest.approx(0.0, abs=1e-6)
    assert s[2] == pytest.approx(0.0, abs=1e-6) and s[3] == pytest.approx(1.0, abs=1e-6)
    assert s[4] == pytest.approx(-0.2) and s[5] == -1
    # a goal to the right of an ego facing +x
    assert il_state(0, 0, 0, 0, 0.0, -0.3, 0, 1)[1] == pytest.approx(-0.3)
    with pytest.raises(ValueError):
        il_state(float("nan"), 0, 0, 0, 0, 0, 0, 1)
    with pytest.raises(ValueError):
        il_state(0, 0, 0, 0, 0, 0, 0, 0)


def test_gear_memory_keeps_the_gear_through_stops():
    g = GearMemory()
    assert g.gear == 1
    assert g.sent(0.3, 0.0, True) == -1          # a reverse move
    assert g.sent(0.0, 1.0, False) == -1         # a brake: the car stands in reverse
    assert g.sent(0.3, 0.0, False, hand_brake=True) == -1
    assert g.sent(float("nan"), 0.0, False) == -1
    assert g.sent(0.05, 0.0, False) == 1         # moving off forward (the expert's first creep)
    g.sent(0.3, 0.0, True)
    g.reset()
    assert g.gear == 1


def _ambiguous_dataset(path, n_per_episode=60, episodes=6, seed=0):
    """Classes F-0.5 (2) and R-0.5 (7) with the same images: only the state's gear tells them apart."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(path, action_table=DEFAULT_ACTION_TABLE, bev_shape=(SIZE_PX, SIZE_PX, 3)) as w:
        for ep in range(episodes):
            for f in range(n_per_episode):
                a = int(rng.choice([2, 7]))
                img = rng.integers(100, 140, (SIZE_PX, SIZE_PX, 3)).astype(np.uint8)
                st = rng.normal(0, 1, len(STATE_FEATURES)).astype(np.float32)
                st[5] = -1.0 if a == 7 else 1.0
                w.add(img, action=a, direction=-1 if a == 7 else 1, seed=ep, level=ep % 3, frame=f, state=st)
    return path


def test_training_learns_what_only_the_state_tells(tmp_path):
    ds = _ambiguous_dataset(tmp_path / "ds")
    cfg = TrainConfig(epochs=12, batch_size=16, learning_rate=3e-3, progress=False, conv_channels=(4, 8, 8),
                      fc_features=(32, 16, 16), val_fraction=0.34)
    with_state = train(ds, tmp_path / "s", cfg)
    image_only = train(ds, tmp_path / "b", cfg.replace(inputs="bev"))
    # the gear decides the class: the state network learns it; the paper's network is at chance
    assert with_state.best_val_accuracy >= 0.95, with_state.history
    assert image_only.best_val_accuracy <= 0.75, image_only.history
    assert load_checkpoint(with_state.best_path).config.state_features == STATE_FEATURES
    assert load_checkpoint(image_only.best_path).config.state_dim == 0


def test_state_checkpoint_round_trip_and_variants(tmp_path):
    ds = _ambiguous_dataset(tmp_path / "ds", n_per_episode=20, episodes=3)
    r = train(ds, tmp_path / "o", TrainConfig(epochs=1, batch_size=16, progress=False, conv_channels=(4, 8, 8),
                                              fc_features=(16, 16, 16)))
    ck = load_checkpoint(r.best_path)
    again = load_checkpoint(save_checkpoint(tmp_path / "again.pt", ck.net, ck.action_table, ck.metadata))
    assert again.config == ck.config and ck.config.state_std[5] > 0
    for k, v in ck.net.state_dict().items():
        assert torch.equal(v, again.net.state_dict()[k]), k
    # the dataset card travels in the checkpoint
    assert ck.metadata["dataset_card"]["num_samples"] == 60 and ck.metadata["train_samples_per_s"] > 0
    rng = np.random.default_rng(1)
    bev = rng.integers(0, 255, (SIZE_PX, SIZE_PX, 3)).astype(np.uint8)
    fwd, rev = (np.array([0.5, 0.1, 1, 0, 0.1, g], np.float32) for g in (1, -1))
    eager = ILPolicy(ck, variant="eager")
    ort = ILPolicy(ck)
    assert ort.backend == "onnxruntime"
    for st in (fwd, rev):
        assert np.allclose(eager.predict(bev, st).probabilities, ort.predict(bev, st).probabilities, atol=1e-5)
    assert not np.allclose(eager.predict(bev, fwd).probabilities, eager.predict(bev, rev).probabilities)
    from icoil.il.errors import InvalidInputError

    with pytest.raises(InvalidInputError):
        ort.predict(bev)                       # the state is required
    with pytest.raises(InvalidInputError):
        ort.predict(bev, np.full(6, np.nan, np.float32))
    with pytest.raises(InvalidInputError):
        ort.predict(bev, np.zeros(5, np.float32))


def test_the_stop_zone_labels_stop_inside_the_slot_only():
    from icoil.il.train import stop_zone_labels

    #                 goal_x  goal_y  cos   sin   v     gear
    state = np.array([[-0.04, 0.01, 1.0, 0.0, -0.3, -1],    # 4 cm before the goal, aligned: stop
                      [0.03, -0.02, 1.0, 0.0, -0.3, -1],    # 3 cm past it: stop
                      [-0.30, 0.00, 1.0, 0.0, -0.3, -1],    # still 30 cm to go: the expert's label
                      [-0.02, 0.08, 1.0, 0.0, -0.3, -1],    # 8 cm to the side: the expert's label
                      [0.00, 0.00, math.cos(0.3), math.sin(0.3), 0.0, -1]],  # 17 deg off: the expert's
                     np.float32)
    action = np.array([8, 8, 8, 7, 9], np.int16)
    out = stop_zone_labels(action, state, STATE_FEATURES, 0, (0.05, 0.05, 8.0))
    assert out.tolist() == [0, 0, 8, 7, 9] and action.tolist() == [8, 8, 8, 7, 9]
    with pytest.raises(Exception, match="stop zone needs"):
        stop_zone_labels(action, state[:, :2], ("goal_x_m", "speed_mps"), 0, (0.05, 0.05, 8.0))
