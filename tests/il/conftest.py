"""Fixtures of the IL tests: a tiny synthetic BEV dataset and a small network."""

from __future__ import annotations

import pytest
import torch

from icoil.il.model import ILNet, ILNetConfig, InputSpec
from .il_synthetic import write_synthetic


@pytest.fixture
def synthetic_dataset(tmp_path):
    return write_synthetic(tmp_path / "ds")


@pytest.fixture
def small_net():
    torch.manual_seed(3)
    cfg = ILNetConfig(input=InputSpec(height_px=32, width_px=32, mean=(0.4, 0.5, 0.6), std=(0.2, 0.3, 0.25)),
                      conv_channels=(4, 8, 8), fc_features=(32, 16, 16))
    return ILNet(cfg).eval()
