"""The IL demonstration dataset: a directory of .npz shards plus a ``card.json`` dataset card.

Layout::

    DATASET/
      card.json                 the dataset card (below), written last by DatasetWriter.close()
      shard_00000.npz, ...      numpy .npz (uncompressed), ``shard_size`` samples each (last one shorter)

Arrays of each shard (N samples, same N for all):

- ``bev``        uint8  N x H x W x 3  ego-centred bird's-eye-view image, RGB
- ``action``     int16  N              class index into the card's action table
- ``direction``  int8   N              +1 while the expert drives forward, -1 in reverse
- ``seed``       int32  N              scenario seed of the episode the frame came from
- ``level``      int8   N              0 easy, 1 normal, 2 hard (see LEVELS)
- ``frame``      int32  N              frame index within the episode (20 Hz control frames)
- ``state``      float32 N x K         what IL is told besides the image (:mod:`icoil.il.state`;
                                       K = len(card ``state_features``), 0 in version-1 datasets)

``card.json``: ``format`` ("icoil-il-dataset"), ``format_version``, ``bev_shape`` [H, W, 3],
``num_samples``, ``samples_forward``, ``samples_reverse``, ``samples_per_class`` (list of M
counts), ``samples_per_level`` ({name: count}), ``seeds`` (sorted distinct), ``episodes``
(number of distinct (level, seed) pairs), ``state_features`` (names of the state columns),
``action_table`` (ActionTable.to_dict()), ``shards``
(file names in order), ``meta`` (free-form, e.g. the collection command).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from icoil.il.actions import ActionTable
from icoil.il.errors import DatasetError, DatasetNotFoundError

__all__ = [
    "DATASET_FORMAT", "DATASET_FORMAT_VERSION", "LEVELS", "FIELDS", "DemoArrays",
    "DatasetWriter", "read_card", "load_dataset", "load_datasets", "build_card", "BevDataset",
]

_LOG = logging.getLogger(__name__)

DATASET_FORMAT = "icoil-il-dataset"
DATASET_FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 1: no ``state`` array
LEVELS = ("easy", "normal", "hard")
FIELDS = {"bev": np.uint8, "action": np.int16, "direction": np.int8, "seed": np.int32,
          "level": np.int8, "frame": np.int32, "state": np.float32}
CARD_NAME = "card.json"


@dataclass(frozen=True, kw_only=True)
class DemoArrays:
    """A whole dataset in memory: the shard arrays concatenated, plus the card."""

    bev: np.ndarray
    action: np.ndarray
    direction: np.ndarray
    seed: np.ndarray
    level: np.ndarray
    frame: np.ndarray
    state: np.ndarray
    card: dict[str, Any]

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @property
    def action_table(self) -> ActionTable:
        """The action table the labels index into."""
        return ActionTable.from_dict(self.card["action_table"])

    @property
    def state_features(self) -> tuple[str, ...]:
        """Names of the state columns (empty for a version-1 dataset)."""
        return tuple(self.card.get("state_features", ()))


def build_card(*, action: np.ndarray, direction: np.ndarray, seed: np.ndarray, level: np.ndarray,
               bev_shape: tuple[int, int, int], action_table: ActionTable, shards: list[str],
               state_features: tuple[str, ...] = (), meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The dataset card for these label arrays (pure: arrays in, dict out)."""
    m = action_table.num_classes
    per_level = np.bincount(level.astype(np.int64), minlength=len(LEVELS)) if level.size else np.zeros(3, int)
    episodes = {(int(lv), int(s)) for lv, s in zip(level.tolist(), seed.tolist())}
    return {
        "format": DATASET_FORMAT,
        "format_version": DATASET_FORMAT_VERSION,
        "bev_shape": [int(v) for v in bev_shape],
        "num_samples": int(action.size),
        "samples_forward": int(np.sum(direction > 0)),
        "samples_reverse": int(np.sum(direction < 0)),
        "samples_per_class": np.bincount(action.astype(np.int64), minlength=m).tolist() if action.size else [0] * m,
        "samples_per_level": {name: int(per_level[i]) for i, name in enumerate(LEVELS)},
        "seeds": sorted({int(s) for s in seed.tolist()}),
        "episodes": len(episodes),
        "state_features": list(state_features),
        "action_table": action_table.to_dict(),
        "shards": list(shards),
        "meta": dict(meta or {}),
    }


class DatasetWriter:
    """Append samples, flush them to shards, write the card on :meth:`close` (a context manager).

    >>> with DatasetWriter(path, action_table=table, bev_shape=(64, 64, 3)) as w:
    ...     w.add(bev, action=3, direction=+1, seed=7, level="easy", frame=0, state=s)

    ``state_features`` names the columns of each sample's ``state`` vector (default: those of
    :mod:`icoil.il.state`); ``()`` writes a dataset without state.
    """

    def __init__(self, directory: str | os.PathLike, *, action_table: ActionTable,
                 bev_shape: tuple[int, int, int] = (64, 64, 3), shard_size: int = 1024,
                 state_features: tuple[str, ...] | None = None, meta: dict[str, Any] | None = None) -> None:
        from icoil.il.state import STATE_FEATURES

        self.directory = Path(directory)
        if (self.directory / CARD_NAME).exists():
            raise DatasetError(f"{self.directory} already holds a dataset; choose a new directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.action_table = action_table
        self.bev_shape = tuple(int(v) for v in bev_shape)
        if len(self.bev_shape) != 3 or self.bev_shape[2] != 3:
            raise DatasetError(f"bev_shape must be (H, W, 3), got {bev_shape}")
        self.shard_size = int(shard_size)
        self.state_features = tuple(STATE_FEATURES if state_features is None else state_features)
        self.meta = dict(meta or {})
        self._buf: dict[str, list] = {k: [] for k in FIELDS}
        self._labels: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS if k != "bev"}
        self._shards: list[str] = []
        self._closed = False

    def add(self, bev: np.ndarray, *, action: int, direction: int, seed: int, level: str | int, frame: int,
            state: np.ndarray | None = None) -> None:
        """Append one sample; ``level`` by name or index; ``direction`` +1 forward / -1 reverse;
        ``state`` one finite value per ``state_features`` (None only when there are none)."""
        if self._closed:
            raise DatasetError("writer is closed")
        bev = np.asarray(bev)
        if bev.dtype != np.uint8 or bev.shape != self.bev_shape:
            raise DatasetError(f"BEV must be uint8 {self.bev_shape}, got {bev.dtype} {bev.shape}")
        if not 0 <= int(action) < self.action_table.num_classes:
            raise DatasetError(f"action {action} outside [0, {self.action_table.num_classes})")
        if int(direction) not in (1, -1):
            raise DatasetError(f"direction must be +1 or -1, got {direction}")
        lv = LEVELS.index(level) if isinstance(level, str) else int(level)
        if not 0 <= lv < len(LEVELS):
            raise DatasetError(f"unknown level {level!r}")
        k = len(self.state_features)
        st = np.zeros(0, np.float32) if state is None and k == 0 else np.asarray(state, dtype=np.float32)
        if st.shape != (k,) or not np.all(np.isfinite(st)):
            raise DatasetError(f"state must be {k} finite values ({', '.join(self.state_features)}), got {state!r}")
        for key, value in (("bev", bev), ("action", action), ("direction", direction),
                           ("seed", seed), ("level", lv), ("frame", frame), ("state", st)):
            self._buf[key].append(value)
        if len(self._buf["action"]) >= self.shard_size:
            self._flush()

    def _flush(self) -> None:
        if not self._buf["action"]:
            return
        arrays = {k: np.asarray(v, dtype=FIELDS[k]) for k, v in self._buf.items()}
        arrays["state"] = arrays["state"].reshape(len(self._buf["action"]), len(self.state_features))
        name = f"shard_{len(self._shards):05d}.npz"
        tmp = self.directory / (name + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, self.directory / name)
        self._shards.append(name)
        for k in self._labels:
            self._labels[k].append(arrays[k])
        self._buf = {k: [] for k in FIELDS}

    def close(self) -> dict[str, Any]:
        """Flush the last shard and write ``card.json``; returns the card."""
        if self._closed:
            return read_card(self.directory)
        self._flush()
        cat = {k: (np.concatenate(v) if v else np.zeros(0, FIELDS[k])) for k, v in self._labels.items()}
        card = build_card(action=cat["action"], direction=cat["direction"], seed=cat["seed"], level=cat["level"],
                          bev_shape=self.bev_shape, action_table=self.action_table, shards=self._shards,
                          state_features=self.state_features, meta=self.meta)
        (self.directory / CARD_NAME).write_text(json.dumps(card, indent=2) + "\n")
        self._closed = True
        _LOG.info("dataset %s: %d samples in %d shards", self.directory, card["num_samples"], len(self._shards))
        return card

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_card(directory: str | os.PathLike) -> dict[str, Any]:
    """The card of a dataset; :class:`DatasetNotFoundError` / :class:`DatasetError` if absent or foreign."""
    path = Path(directory) / CARD_NAME
    if not path.is_file():
        raise DatasetNotFoundError(f"no dataset card at {path}")
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable dataset card: {exc}") from exc
    if card.get("format") != DATASET_FORMAT or card.get("format_version") not in READABLE_VERSIONS:
        raise DatasetError(f"{path}: not an {DATASET_FORMAT} card of version {READABLE_VERSIONS}")
    return card


def load_dataset(directory: str | os.PathLike) -> DemoArrays:
    """Read every shard into memory and check it against the card."""
    directory = Path(directory)
    card = read_card(directory)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}
    k_state = len(card.get("state_features", ()))
    for name in card["shards"]:
        try:
            with np.load(directory / name, allow_pickle=False) as z:
                n = z["action"].shape[0]
                for k, dtype in FIELDS.items():
                    a = z[k] if k != "state" or "state" in z else np.zeros((n, 0), np.float32)
                    if k == "state" and a.shape[1:] != (k_state,):
                        raise DatasetError(f"{name}: state is {a.shape}, the card names {k_state} features")
                    if a.dtype != dtype or a.shape[0] != n:
                        raise DatasetError(f"{name}: field {k} is {a.dtype} x {a.shape[0]}, want {np.dtype(dtype)} x {n}")
                    parts[k].append(a)
        except (OSError, KeyError, ValueError) as exc:
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(f"{directory / name}: unreadable shard: {exc}") from exc
    shape = tuple(card["bev_shape"])
    empty = {"bev": (0, *shape), "state": (0, k_state)}
    arrays = {k: (np.concatenate(v) if v else np.zeros(empty.get(k, 0), FIELDS[k])) for k, v in parts.items()}
    if arrays["bev"].shape[1:] != shape or len(arrays["action"]) != card["num_samples"]:
        raise DatasetError(f"{directory}: shards hold {arrays['bev'].shape}, card says {card['num_samples']} x {shape}")
    m = len(ActionTable.from_dict(card["action_table"]).classes)
    if arrays["action"].size and (arrays["action"].min() < 0 or arrays["action"].max() >= m):
        raise DatasetError(f"{directory}: action labels outside [0, {m})")
    return DemoArrays(card=card, **arrays)


def load_datasets(directories) -> DemoArrays:
    """One or several datasets (e.g. the expert's and each DAgger round's) as one :class:`DemoArrays`.

    They must share the action table, the BEV shape and the state features. The merged card
    counts the union (``build_card``); its ``meta`` lists each part's card meta under ``parts``.
    A (level, seed) episode present in two parts stays two sets of samples of one episode.
    """
    dirs = [directories] if isinstance(directories, (str, os.PathLike)) else list(directories)
    if not dirs:
        raise DatasetError("no dataset given")
    parts = [load_dataset(d) for d in dirs]
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    for d, p in zip(dirs[1:], parts[1:]):
        for key in ("action_table", "bev_shape", "state_features"):
            if p.card.get(key) != first.card.get(key):
                raise DatasetError(f"{d}: {key} differs from {dirs[0]}'s; these datasets cannot be merged")
    cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in FIELDS}
    card = build_card(action=cat["action"], direction=cat["direction"], seed=cat["seed"], level=cat["level"],
                      bev_shape=tuple(first.card["bev_shape"]), action_table=first.action_table, shards=[],
                      state_features=first.state_features,
                      meta={"parts": [{"dataset": str(d), **p.card.get("meta", {})} for d, p in zip(dirs, parts)]})
    return DemoArrays(card=card, **cat)


class BevDataset(Dataset):
    """A torch Dataset over (some indices of) a :class:`DemoArrays`.

    Items are ``(image, state, label)``: a float32 tensor 3 x H x W of raw pixel values 0..255
    (the network normalises), the float32 state vector (K values, K = 0 without state) and an
    int64 class index. ``__getitems__`` serves whole batches with one gather, which DataLoader
    uses when present.
    """

    def __init__(self, arrays: DemoArrays, indices: np.ndarray | None = None) -> None:
        idx = np.arange(len(arrays)) if indices is None else np.asarray(indices, dtype=np.int64)
        self._bev = torch.from_numpy(np.ascontiguousarray(arrays.bev[idx]))
        self._state = torch.from_numpy(np.ascontiguousarray(arrays.state[idx], dtype=np.float32))
        self._labels = torch.from_numpy(arrays.action[idx].astype(np.int64))

    def __len__(self) -> int:
        return int(self._labels.shape[0])

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self._bev[i].permute(2, 0, 1).float(), self._state[i], self._labels[i]

    def __getitems__(self, indices: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        idx = torch.as_tensor(indices, dtype=torch.int64)
        # N x C x H x W in channels-last memory (the uint8 images' own layout: no transpose copy)
        return self._bev[idx].permute(0, 3, 1, 2).float(), self._state[idx], self._labels[idx]

    @property
    def labels(self) -> torch.Tensor:
        """All labels (int64)."""
        return self._labels
