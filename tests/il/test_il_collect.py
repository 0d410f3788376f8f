"""icoil collect: the CO expert drives the twin in-process; a tiny dataset and its card."""

from __future__ import annotations

import json

import numpy as np
import torch
import pytest

from icoil.il.actions import ActionTable
from icoil.il.collect import CollectConfig, collect, intent_label, parse_seeds, stop_run_mask, trim_dataset
from icoil.il.dataset import load_dataset
from icoil.il.errors import ILError
from icoil.il.model import ILNet, ILNetConfig, InputSpec, save_checkpoint


def test_intent_label_moves_off_from_a_standstill():
    t = ActionTable()
    assert t.encode(0.05, 0.0, 0.0, True) == t.STOP_INDEX          # what encode alone says
    assert intent_label(t, 0.05, 0.0, 0.0, True) == t.encode(0.3, 0.0, 0.0, True)
    assert intent_label(t, 0.05, 0.0, -0.9, False) == t.encode(0.3, 0.0, -1.0, False)
    assert intent_label(t, 0.0, 0.3, 0.0, False) == t.STOP_INDEX    # braking stays stop
    assert intent_label(t, 0.0, 0.0, 0.0, False) == t.STOP_INDEX    # coasting stays stop
    assert intent_label(t, 0.2, 0.0, 0.0, False, hand_brake=True) == t.STOP_INDEX


def test_parse_seeds():
    assert parse_seeds("0:5") == (0, 5) and parse_seeds("7") == (7, 8)
    for bad in ("5:5", "a:b", "-1:3"):
        with pytest.raises(ILError):
            parse_seeds(bad)


def test_tiny_collection_has_a_card_and_both_directions(tmp_path):
    # seed 0 starts close: the expert's forward leg is short, so 150 frames reach the reverse leg
    cfg = CollectConfig(levels=("easy",), seed_start=0, seed_stop=1, max_frames=150, stride_forward=3,
                        stride_reverse=3, progress=False)
    card = collect(tmp_path / "ds", cfg, command="test")
    assert card["num_samples"] == 50
    assert card["samples_forward"] > 5 and card["samples_reverse"] > 5
    assert card["samples_forward"] + card["samples_reverse"] == card["num_samples"]
    assert sum(card["samples_per_class"]) == card["num_samples"] and card["episodes"] == 1
    assert card["seeds"] == [0] and card["bev_shape"] == [64, 64, 3]
    meta = card["meta"]
    assert meta["command"] == "test" and meta["collect_config"]["seed_stop"] == 1
    assert meta["episodes_detail"][0]["start"] == "close" and meta["episodes_detail"][0]["perturbed_frames"] == 0
    arrays = load_dataset(tmp_path / "ds")
    assert arrays.bev.shape == (50, 64, 64, 3) and np.all(arrays.frame % 3 == 0)
    rev = arrays.direction == -1
    assert arrays.action[rev & (arrays.action != 0)].min() >= 6      # reverse frames carry reverse classes
    assert arrays.action[~rev & (arrays.action != 0)].max() <= 5
    assert arrays.bev.std() > 10                                     # real rendered images, not blank
    assert json.loads((tmp_path / "ds" / "card.json").read_text())["num_samples"] == 50


def test_dagger_segments_with_a_learner_or_a_noisy_expert(tmp_path):
    torch.manual_seed(0)  # the learner's weights decide its actions, and so the frames recorded
    net = ILNet(ILNetConfig(input=InputSpec(height_px=64, width_px=64), conv_channels=(4, 8, 8),
                            fc_features=(16, 16, 16)))
    ckpt = save_checkpoint(tmp_path / "learner.pt", net, ActionTable())
    for name, learner in (("noisy", None), ("learner", str(ckpt))):
        cfg = CollectConfig(levels=("normal",), seed_start=2, seed_stop=3, max_frames=40, dagger_p=1.0,
                            segment_frames=10, learner=learner, stride_forward=4, progress=False)
        card = collect(tmp_path / name, cfg)
        ep = card["meta"]["episodes_detail"][0]
        assert ep["perturbed_frames"] == ep["frames"] - 10 > 0     # every segment but the first
        # recorded every 4th frame forward, every 2nd in reverse: how many depends on the path driven
        assert 0 < card["num_samples"] <= ep["frames"] // 2
    cfg = CollectConfig(levels=("normal",), seed_start=2, seed_stop=3, max_frames=20, dagger_p=1.0,
                        segment_frames=10, learner=str(ckpt), perturb_first_segment=True, progress=False)
    ep = collect(tmp_path / "from_start", cfg)["meta"]["episodes_detail"][0]
    assert ep["perturbed_frames"] == ep["frames"] == 20                # the learner starts it too


def test_bad_config_is_refused():
    with pytest.raises(ILError):
        CollectConfig(levels=("sensitivity",))
    with pytest.raises(ILError):
        CollectConfig(dagger_p=1.5)


def test_stop_run_mask_keeps_at_most_n_stops_in_a_row_per_episode():
    action = np.array([0, 0, 0, 3, 0, 0, 0, 0, 0, 0])
    episode = np.array([1, 1, 1, 1, 1, 1, 1, 2, 2, 2])
    frame = np.array([0, 1, 2, 3, 4, 5, 6, 0, 1, 2])
    keep = stop_run_mask(action, episode, frame, 0, 2)
    assert keep.tolist() == [True, True, False, True, True, True, False, True, True, False]
    shuffled = np.random.default_rng(0).permutation(10)  # order in the arrays does not matter
    assert np.array_equal(stop_run_mask(action[shuffled], episode[shuffled], frame[shuffled], 0, 2), keep[shuffled])


def test_trim_copies_a_dataset_without_long_stop_runs(synthetic_dataset, tmp_path):
    src = load_dataset(synthetic_dataset)
    card = trim_dataset(synthetic_dataset, tmp_path / "trim", max_stop_run=1)
    episode = src.level.astype(np.int64) * (1 << 32) + src.seed
    keep = stop_run_mask(src.action, episode, src.frame, 0, 1)
    out = load_dataset(tmp_path / "trim")
    assert card["num_samples"] == int(keep.sum()) == len(out) and card["meta"]["samples_before_trim"] == len(src)
    assert np.array_equal(out.bev, src.bev[keep]) and np.array_equal(out.action, src.action[keep])
    with pytest.raises(ILError):
        trim_dataset(synthetic_dataset, tmp_path / "t0", max_stop_run=0)
