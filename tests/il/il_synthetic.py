"""Helpers of the IL tests: a tiny synthetic BEV dataset (learnable class patterns)."""

from __future__ import annotations

import numpy as np

from icoil.il.actions import DEFAULT_ACTION_TABLE
from icoil.il.dataset import DatasetWriter

SIZE_PX = 16


def synthetic_bev(action: int, rng: np.random.Generator, size: int = SIZE_PX) -> np.ndarray:
    """An image whose pattern depends on the class (learnable), plus noise."""
    img = np.zeros((size, size, 3), np.uint8)
    img[..., action % 3] = 180
    img[: size // 2, :, :] = 255 if action >= 3 else 0
    noise = rng.integers(0, 50, img.shape)
    return np.clip(img.astype(np.int64) + noise, 0, 255).astype(np.uint8)


def synthetic_state(action: int, rng: np.random.Generator) -> np.ndarray:
    """A state vector (icoil.il.state's six features) whose gear is the class's and the rest noise."""
    s = rng.normal(0.0, 1.0, 6).astype(np.float32)
    s[5] = -1.0 if action >= 6 else 1.0
    return s


def write_synthetic(path, *, episodes: int = 4, per_episode: int = 30, shard_size: int = 25, seed: int = 0):
    """A dataset of ``episodes`` x ``per_episode`` samples over classes 0..5 (fwd) and 6..8 (rev)."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(path, action_table=DEFAULT_ACTION_TABLE, bev_shape=(SIZE_PX, SIZE_PX, 3),
                       shard_size=shard_size, meta={"source": "synthetic test"}) as w:
        for ep in range(episodes):
            for f in range(per_episode):
                a = int(rng.integers(0, 9))
                w.add(synthetic_bev(a, rng), action=a, direction=-1 if a >= 6 else 1,
                      seed=100 + ep, level=ep % 3, frame=f, state=synthetic_state(a, rng))
    return path
