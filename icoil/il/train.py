"""Training of the IL network: cross-entropy on expert demonstrations, seeded, with validation.

``train(dataset_dir, out_dir, config)`` writes into ``out_dir``:

- ``best.pt`` (highest validation accuracy, ties to lower validation loss) and ``last.pt``;
- ``history.json`` (per-epoch train/validation loss and accuracy) and ``curves.png``;
- ``confusion.npy`` (M x M int64, rows true, columns predicted, best model on the validation
  split) and ``confusion.png``;
- ``split.json``: which (level, seed) episodes were held out.

The validation split holds out whole episodes ((level, seed) pairs) so that neighbouring,
near-identical frames never sit on both sides; with a single episode it falls back to a split
by sample. The input normalisation (per-channel mean and std, and the state features' mean and
std) is measured on the training split and saved in the checkpoint.

``inputs="bev+state"`` (the default, when the dataset has state) gives the network the state
vector of :mod:`icoil.il.state` beside the image; ``inputs="bev"`` trains the paper's image-only
network. The whole training split sits in memory as one uint8 tensor; batches are gathered from
it with one index each, and torch uses every core (``num_threads``). The learning rate follows
a cosine from ``learning_rate`` to 0 over the epochs (``lr_schedule="constant"``: the paper's
fixed rate). ``class_weighting="inverse_sqrt"`` weighs each class's loss by 1/sqrt of its share
(rare classes, the turns and stops at cusps, count more; "none": plain cross-entropy).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from icoil.il.dataset import BevDataset, DemoArrays, load_datasets
from icoil.il.errors import DatasetError
from icoil.il.model import ILNet, ILNetConfig, InputSpec, load_checkpoint, save_checkpoint

INPUTS = ("bev+state", "bev")
LR_SCHEDULES = ("cosine", "constant")
CLASS_WEIGHTINGS = ("inverse_sqrt", "none")
from icoil.il.plots import confusion_matrix, plot_confusion, plot_curves

__all__ = ["TrainConfig", "TrainResult", "train", "split_episodes", "measure_normalisation"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training hyper-parameters. ``device``: "auto" (CUDA if present, else CPU), "cpu" or "cuda"."""

    epochs: int = 300
    batch_size: int = 64
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.15
    seed: int = 0
    device: str = "auto"
    progress: bool = True
    conv_channels: tuple[int, int, int] = (16, 32, 32)
    conv_kernel: int = 3
    fc_features: tuple[int, int, int] = (128, 64, 32)
    inputs: str = "bev+state"        # "bev": the paper's image-only network
    lr_schedule: str = "cosine"
    class_weighting: str = "inverse_sqrt"
    num_threads: int | None = None   # torch threads (None: every core)
    # IL's stop zone: a sample whose state puts the goal within (x, y) metres and yaw degrees of
    # the ego pose is labelled stop (None: the expert's labels as they are). Docs: il.md "Labels".
    stop_zone: tuple[float, float, float] | None = (0.05, 0.05, 8.0)
    # "auto": bfloat16 autocast where the CPU has native bf16 (oneDNN; float32 weights and
    # optimizer), else float32; "fp32": float32 throughout
    precision: str = "auto"

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.learning_rate > 0:
            raise ValueError("epochs, batch_size and learning_rate must be positive")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {self.inputs!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"precision must be auto, fp32 or bf16, got {self.precision!r}")
        if self.class_weighting not in CLASS_WEIGHTINGS:
            raise ValueError(f"class_weighting must be one of {CLASS_WEIGHTINGS}, got {self.class_weighting!r}")

    def replace(self, **changes) -> "TrainConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, kw_only=True)
class TrainResult:
    """What :func:`train` produced."""

    best_path: Path
    last_path: Path
    best_epoch: int
    best_val_accuracy: float
    history: dict[str, list[float]]
    confusion: np.ndarray
    device: str
    samples_per_s: float  # training throughput (samples through forward + backward per second)


def split_episodes(arrays: DemoArrays, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation sample indices, holding out whole (level, seed) episodes."""
    n = len(arrays)
    if n < 2:
        raise DatasetError(f"need at least 2 samples to train with a validation split, got {n}")
    rng = np.random.default_rng(seed)
    episode = arrays.level.astype(np.int64) * (1 << 32) + arrays.seed.astype(np.int64)
    groups = np.unique(episode)
    if len(groups) >= 2:
        n_val = min(max(1, round(val_fraction * len(groups))), len(groups) - 1)
        val_groups = rng.permutation(groups)[:n_val]
        is_val = np.isin(episode, val_groups)
    else:
        n_val = min(max(1, round(val_fraction * n)), n - 1)
        is_val = np.zeros(n, dtype=bool)
        is_val[rng.permutation(n)[:n_val]] = True
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def measure_normalisation(bev: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel mean and std of uint8 images N x H x W x C, in [0, 1] pixel units (std >= 1e-3)."""
    return _mean_std(bev.reshape(-1, bev.shape[-1]).astype(np.float64) / 255.0)


def _mean_std(x: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Column means and stds (std >= 1e-3) of a float64 N x K array."""
    return tuple(float(v) for v in x.mean(axis=0)), tuple(float(v) for v in np.maximum(x.std(axis=0), 1e-3))


def measure_state_normalisation(state: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-feature mean and std of states N x K (std >= 1e-3)."""
    return ((), ()) if state.shape[1] == 0 else _mean_std(state.astype(np.float64))


def stop_zone_labels(action: np.ndarray, state: np.ndarray, features: tuple[str, ...], stop_index: int,
                     zone: tuple[float, float, float]) -> np.ndarray:
    """The labels with every sample inside the goal's stop zone set to ``stop_index``.

    IL has one speed, a 0.3 m/s creep. The expert creeps the last centimetres to the goal at a
    few cm/s and brakes once there, so its stop labels come where a 0.3 m/s learner has already
    passed the goal: a learner that copies them reverses into the back curb (the image-and-state
    model did, on every such episode). Inside the zone (|goal_x| <= x, |goal_y| <= y, the heading
    error <= yaw degrees: the whole footprint is then inside the slot, as the judge wants it) the
    label is stop, so IL brakes while it is still in the slot. Pure: arrays in, labels out.
    """
    need = ("goal_x_m", "goal_y_m", "goal_cos_yaw", "goal_sin_yaw")
    if not all(f in features for f in need):
        raise DatasetError(f"the stop zone needs the state features {need}; the dataset has {features}")
    gx, gy, gc, gs = (state[:, features.index(f)] for f in need)
    zx, zy, zyaw = zone
    inside = (np.abs(gx) <= zx) & (np.abs(gy) <= zy) & (np.abs(np.arctan2(gs, gc)) <= np.deg2rad(zyaw))
    out = action.copy()
    out[inside] = stop_index
    return out


def class_weights(labels: np.ndarray, num_classes: int, kind: str) -> torch.Tensor | None:
    """Loss weight per class: 1/sqrt(share) normalised to a sample-weighted mean of 1 ("inverse_sqrt"),
    or None ("none"). A class absent from the training split gets the largest present weight."""
    if kind == "none":
        return None
    counts = np.bincount(labels.astype(np.int64), minlength=num_classes).astype(np.float64)
    w = np.zeros(num_classes)
    present = counts > 0
    w[present] = 1.0 / np.sqrt(counts[present] / counts.sum())
    w[~present] = w[present].max() if present.any() else 1.0
    w /= float((w * counts).sum() / max(counts.sum(), 1.0))
    return torch.tensor(w, dtype=torch.float32)


def _use_bf16(precision: str, device: torch.device) -> bool:
    if precision == "fp32":
        return False
    if device.type == "cuda":
        return precision == "bf16"
    try:
        native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        native = False
    return precision == "bf16" or native


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _evaluate(net: ILNet, loader: DataLoader, device: torch.device) -> tuple[float, float, np.ndarray, np.ndarray]:
    net.eval()
    total, loss_sum, truth, pred = 0, 0.0, [], []
    with torch.no_grad():
        for x, st, y in loader:
            x, y = x.to(device), y.to(device)
            logits = net(x, st.to(device) if st.shape[1] else None)
            loss_sum += float(nn.functional.cross_entropy(logits, y, reduction="sum"))
            total += int(y.numel())
            truth.append(y.cpu().numpy())
            pred.append(logits.argmax(dim=1).cpu().numpy())
    t, p = np.concatenate(truth), np.concatenate(pred)
    return loss_sum / max(total, 1), float(np.mean(t == p)) if total else 0.0, t, p


def train(dataset_dir, out_dir: str | os.PathLike, config: TrainConfig | None = None) -> TrainResult:
    """Train on the dataset at ``dataset_dir`` (or the union of a list of them: the expert's and
    the DAgger rounds'), writing checkpoints and figures to ``out_dir``."""
    config = config or TrainConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.num_threads or max(1, os.cpu_count() or 1))
    arrays = load_datasets(dataset_dir)
    table = arrays.action_table
    features = arrays.state_features if config.inputs == "bev+state" else ()
    if config.inputs == "bev+state" and not features:
        raise DatasetError(f"{dataset_dir} holds no state (a version-1 dataset): train with inputs='bev'")
    relabelled = 0
    if config.stop_zone is not None and arrays.state_features:
        action = stop_zone_labels(arrays.action, arrays.state, arrays.state_features, table.STOP_INDEX,
                                  config.stop_zone)
        relabelled = int(np.sum(action != arrays.action))
        arrays = dataclasses.replace(arrays, action=action)
    if not features:
        arrays = dataclasses.replace(arrays, state=np.zeros((len(arrays), 0), np.float32))
    train_idx, val_idx = split_episodes(arrays, config.val_fraction, config.seed)
    mean, std = measure_normalisation(arrays.bev[train_idx])
    s_mean, s_std = measure_state_normalisation(arrays.state[train_idx])
    h, w, c = arrays.card["bev_shape"]
    net_config = ILNetConfig(input=InputSpec(height_px=h, width_px=w, channels=c, mean=mean, std=std),
                             conv_channels=config.conv_channels, conv_kernel=config.conv_kernel,
                             fc_features=config.fc_features, num_classes=table.num_classes,
                             state_features=features, state_mean=s_mean, state_std=s_std)
    torch.manual_seed(config.seed)
    device = _device(config.device)
    # channels-last memory: the max-pools and convolutions run 1.5x faster on the CPU than in
    # NCHW, and the uint8 H x W x C images already are channels-last
    net = ILNet(net_config).to(device, memory_format=torch.channels_last)
    bf16 = _use_bf16(config.precision, device)
    gen = torch.Generator().manual_seed(config.seed)
    train_loader = DataLoader(BevDataset(arrays, train_idx), batch_size=config.batch_size, shuffle=True,
                              generator=gen, collate_fn=_identity)
    val_loader = DataLoader(BevDataset(arrays, val_idx), batch_size=max(config.batch_size, 256),
                            collate_fn=_identity)
    weights = class_weights(arrays.action[train_idx], table.num_classes, config.class_weighting)
    weights = weights.to(device) if weights is not None else None
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    steps = config.epochs * len(train_loader)
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, steps))
             if config.lr_schedule == "cosine" else None)
    history: dict[str, list[float]] = {k: [] for k in ("train_loss", "train_accuracy", "val_loss", "val_accuracy")}
    meta = {"train_config": _plain(dataclasses.asdict(config)),
            "dataset": [str(d) for d in dataset_dir] if isinstance(dataset_dir, (list, tuple)) else str(dataset_dir),
            "dataset_card": _card_summary(arrays.card),
            "num_train": int(train_idx.size), "num_val": int(val_idx.size), "torch": str(torch.__version__),
            "autocast_bf16": bf16, "stop_zone_relabelled": relabelled,
            "class_weights": None if weights is None else [round(float(v), 4) for v in weights.cpu()]}
    best_key, best_epoch, best_acc = (-math.inf, -math.inf), 0, 0.0
    best_path, last_path = out / "best.pt", out / "last.pt"
    _LOG.info("training on %s: %d train / %d val samples, %d classes, inputs %s, device %s, %d threads, %s",
              dataset_dir, train_idx.size, val_idx.size, table.num_classes, config.inputs, device,
              torch.get_num_threads(), "bf16 autocast" if bf16 else "fp32")
    t0 = time.monotonic()
    train_s, seen_total = 0.0, 0
    bar = tqdm(range(1, config.epochs + 1), desc="train", unit="epoch", disable=not config.progress)
    for epoch in bar:
        net.train()
        seen, loss_sum, correct = 0, 0.0, 0
        t_epoch = time.perf_counter()
        for x, st, y in train_loader:
            x, y = x.to(device, memory_format=torch.channels_last), y.to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                logits = net(x, st.to(device) if features else None)
            loss = nn.functional.cross_entropy(logits.float(), y, weight=weights)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            seen += int(y.numel())
            loss_sum += float(loss.detach()) * int(y.numel())
            correct += int((logits.argmax(dim=1) == y).sum())
        train_s += time.perf_counter() - t_epoch
        seen_total += seen
        val_loss, val_acc, _, _ = _evaluate(net, val_loader, device)
        history["train_loss"].append(loss_sum / seen)
        history["train_accuracy"].append(correct / seen)
        history["val_loss"].append(val_loss)
        history["val_accuracy"].append(val_acc)
        bar.set_postfix(loss=f"{loss_sum / seen:.3f}", val_acc=f"{val_acc:.3f}",
                        rate=f"{seen_total / max(train_s, 1e-9):.0f}/s")
        if (val_acc, -val_loss) > best_key:
            best_key, best_epoch, best_acc = (val_acc, -val_loss), epoch, val_acc
            save_checkpoint(best_path, _on_cpu(net, net_config), table,
                            {**meta, "epoch": epoch, "val_accuracy": val_acc, "val_loss": val_loss})
    rate = seen_total / max(train_s, 1e-9)
    meta.update(train_samples_per_s=round(rate, 1), train_wall_s=round(time.monotonic() - t0, 1),
                epochs_run=config.epochs)
    save_checkpoint(last_path, _on_cpu(net, net_config), table,
                    {**meta, "epoch": config.epochs, "val_accuracy": history["val_accuracy"][-1],
                     "val_loss": history["val_loss"][-1]})
    best = load_checkpoint(best_path)  # (its metadata gets the whole run's figures too)
    save_checkpoint(best_path, best.net, table, {**best.metadata, **meta})
    best_net = best.net.to(device)
    _, _, truth, pred = _evaluate(best_net, val_loader, device)
    confusion = confusion_matrix(truth, pred, table.num_classes)
    np.save(out / "confusion.npy", confusion)
    labels = [table.label(i) for i in range(table.num_classes)]
    plot_confusion(confusion, labels, out / "confusion.png",
                   title=f"held-out episodes, epoch {best_epoch}, accuracy {best_acc:.3f}")
    plot_curves(history, out / "curves.png")
    (out / "history.json").write_text(json.dumps(history) + "\n")
    split = {"val_episodes": sorted({(int(arrays.level[i]), int(arrays.seed[i])) for i in val_idx})}
    (out / "split.json").write_text(json.dumps(split) + "\n")
    _LOG.info("trained %d epochs in %.1f s; best epoch %d, val accuracy %.3f", config.epochs,
              time.monotonic() - t0, best_epoch, best_acc)
    return TrainResult(best_path=best_path, last_path=last_path, best_epoch=best_epoch,
                       best_val_accuracy=best_acc, history=history, confusion=confusion, device=str(device),
                       samples_per_s=rate)


def _card_summary(card: dict) -> dict:
    """The dataset card without its per-episode detail (kept small inside every checkpoint)."""
    meta = dict(card.get("meta", {}))
    meta.pop("episodes_detail", None)
    return {**{k: v for k, v in card.items() if k not in ("meta", "shards", "seeds")},
            "seeds": [min(card["seeds"]), max(card["seeds"])] if card.get("seeds") else [], "meta": meta}


def _identity(batch):
    return batch


def _on_cpu(net: ILNet, config: ILNetConfig) -> ILNet:
    if next(net.parameters()).device.type == "cpu":
        return net
    cpu = ILNet(config)
    cpu.load_state_dict({k: v.cpu() for k, v in net.state_dict().items()})
    return cpu


def _plain(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
