"""The paper's IL network and its checkpoint format.

Network (paper §IV-A): a feature extractor of three layers, each (conv, ReLU, max-pool 2x2),
then a state-action network of four fully connected layers, then a softmax. ``forward`` returns
the logits (cross-entropy trains on them); :meth:`ILNet.probabilities` applies the softmax.

Input: a batch of BEV images as float tensors N x C x H x W holding raw pixel values in
[0, 255] (the uint8 image cast to float, channels RGB). The per-channel normalisation
``(x / 255 - mean) / std`` happens inside the network (buffers), so a checkpoint carries it and
every inference path applies the same one.

Beyond the paper, optionally (``ILNetConfig.state_features`` non-empty): a state vector
N x K (:mod:`icoil.il.state`: the goal in the ego frame, the speed, the gear), normalised by
buffers as the image is, through one fully connected layer of ``state_width`` and a ReLU, and
concatenated with the flattened image features before the state-action network. With no state
features the network is exactly the paper's.

Checkpoint (``torch.save`` of a plain dict, loaded with ``weights_only=True``)::

    {"format": "icoil-il-checkpoint", "format_version": 1,
     "net_config": {...ILNetConfig...}, "action_table": {...ActionTable.to_dict()...},
     "state_dict": {name: tensor}, "metadata": {free-form JSON-like data}}
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from icoil.il.actions import ActionTable
from icoil.il.errors import IncompatibleModelError, InvalidActionError, ModelNotFoundError

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_FORMAT_VERSION",
    "InputSpec",
    "ILNetConfig",
    "ILNet",
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "default_model_path",
]

_LOG = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "icoil-il-checkpoint"
CHECKPOINT_FORMAT_VERSION = 2
READABLE_CHECKPOINT_VERSIONS = (1, 2)  # version 1: the paper's image-only network


@dataclass(frozen=True, kw_only=True)
class InputSpec:
    """What the network expects: an ego-centred BEV image, H x W x C uint8 RGB, and its normalisation.

    ``mean`` and ``std`` are per channel, in units of the [0, 1]-scaled pixel.
    """

    height_px: int = 64
    width_px: int = 64
    channels: int = 3
    mean: tuple[float, ...] = (0.5, 0.5, 0.5)
    std: tuple[float, ...] = (0.25, 0.25, 0.25)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", tuple(float(m) for m in self.mean))
        object.__setattr__(self, "std", tuple(float(s) for s in self.std))
        if self.height_px < 8 or self.width_px < 8 or self.height_px % 8 or self.width_px % 8:
            raise ValueError(f"BEV size must be multiples of 8 (three 2x2 pools), got {self.height_px}x{self.width_px}")
        if self.channels < 1 or len(self.mean) != self.channels or len(self.std) != self.channels:
            raise ValueError("mean and std need one value per channel")
        if any(s <= 0 for s in self.std):
            raise ValueError(f"std must be positive, got {self.std}")

    @property
    def hwc(self) -> tuple[int, int, int]:
        """The image shape (height, width, channels) a BEV must have."""
        return (self.height_px, self.width_px, self.channels)


@dataclass(frozen=True, kw_only=True)
class ILNetConfig:
    """Frozen architecture of :class:`ILNet`; stored inside every checkpoint.

    ``conv_channels``: output channels of the three conv layers (kernel ``conv_kernel``, stride 1,
    'same' padding). ``fc_features``: widths of the three hidden fully connected layers; the
    fourth maps to ``num_classes``.
    """

    input: InputSpec = field(default_factory=InputSpec)
    conv_channels: tuple[int, int, int] = (16, 32, 32)
    conv_kernel: int = 3
    fc_features: tuple[int, int, int] = (128, 64, 32)
    num_classes: int = 11
    # the state vector beside the image (empty: the paper's image-only network); its
    # normalisation (x - mean) / std, one value per feature, measured on the training split
    state_features: tuple[str, ...] = ()
    state_mean: tuple[float, ...] = ()
    state_std: tuple[float, ...] = ()
    state_width: int = 32

    def __post_init__(self) -> None:
        object.__setattr__(self, "conv_channels", tuple(int(c) for c in self.conv_channels))
        object.__setattr__(self, "fc_features", tuple(int(c) for c in self.fc_features))
        object.__setattr__(self, "state_features", tuple(str(c) for c in self.state_features))
        k = len(self.state_features)
        object.__setattr__(self, "state_mean", tuple(float(c) for c in self.state_mean) or (0.0,) * k)
        object.__setattr__(self, "state_std", tuple(float(c) for c in self.state_std) or (1.0,) * k)
        if len(self.state_mean) != k or len(self.state_std) != k or any(not v > 0 for v in self.state_std):
            raise ValueError("state_mean and state_std need one value per state feature (std > 0)")
        if k and self.state_width < 1:
            raise ValueError(f"state_width must be positive, got {self.state_width}")
        if len(self.conv_channels) != 3 or len(self.fc_features) != 3:
            raise ValueError("the paper's network has 3 conv layers and 4 fully connected layers")
        if self.conv_kernel < 1 or self.conv_kernel % 2 == 0:
            raise ValueError(f"conv_kernel must be odd and positive, got {self.conv_kernel}")
        if self.num_classes < 2 or min(self.conv_channels + self.fc_features) < 1:
            raise ValueError("layer widths must be positive and num_classes >= 2")

    def to_dict(self) -> dict:
        """Plain-data form (nested dicts and lists)."""
        d = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @property
    def state_dim(self) -> int:
        """K, the length of the state vector (0: image only)."""
        return len(self.state_features)

    @classmethod
    def from_dict(cls, data: dict) -> "ILNetConfig":
        """Inverse of :meth:`to_dict`; ``TypeError``/``ValueError`` on bad fields."""
        data = dict(data)
        data["input"] = InputSpec(**data["input"])
        return cls(**data)


class ILNet(nn.Module):
    """3 x (conv, ReLU, max-pool) [+ the state branch] + 4 fully connected layers; ``forward`` returns logits."""

    def __init__(self, config: ILNetConfig) -> None:
        super().__init__()
        self.config = config
        spec = config.input
        c1, c2, c3 = config.conv_channels
        k = config.conv_kernel
        pad = k // 2
        self.features = nn.Sequential(
            nn.Conv2d(spec.channels, c1, k, padding=pad), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(c1, c2, k, padding=pad), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(c2, c3, k, padding=pad), nn.ReLU(), nn.MaxPool2d(2),
        )
        flat = c3 * (spec.height_px // 8) * (spec.width_px // 8)
        k = config.state_dim
        self.state_net = nn.Sequential(nn.Linear(k, config.state_width), nn.ReLU()) if k else None
        f1, f2, f3 = config.fc_features
        self.head = nn.Sequential(
            nn.Linear(flat + (config.state_width if k else 0), f1), nn.ReLU(),
            nn.Linear(f1, f2), nn.ReLU(),
            nn.Linear(f2, f3), nn.ReLU(),
            nn.Linear(f3, config.num_classes),
        )
        std = torch.tensor(spec.std, dtype=torch.float32).view(1, -1, 1, 1)
        mean = torch.tensor(spec.mean, dtype=torch.float32).view(1, -1, 1, 1)
        self.register_buffer("input_scale", 1.0 / (255.0 * std))
        self.register_buffer("input_shift", -mean / std)
        if k:
            s_std = torch.tensor(config.state_std, dtype=torch.float32).view(1, -1)
            s_mean = torch.tensor(config.state_mean, dtype=torch.float32).view(1, -1)
            self.register_buffer("state_scale", 1.0 / s_std)
            self.register_buffer("state_shift", -s_mean / s_std)

    def forward(self, x: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """Logits N x M for raw-pixel float images N x C x H x W (values 0..255) and, when the
        network has state features, their state vectors N x K (float32)."""
        x = x * self.input_scale + self.input_shift
        z = torch.flatten(self.features(x), 1)
        if self.state_net is not None:
            if state is None:
                raise ValueError(f"this network needs the state {self.config.state_features}")
            z = torch.cat((z, self.state_net(state * self.state_scale + self.state_shift)), dim=1)
        return self.head(z)

    def probabilities(self, x: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """Softmax of the logits: N x M action probabilities."""
        return torch.softmax(self.forward(x, state), dim=1)


@dataclass(frozen=True, kw_only=True)
class Checkpoint:
    """A loaded checkpoint: the network (eval mode, CPU), its config, action table and metadata."""

    net: ILNet
    config: ILNetConfig
    action_table: ActionTable
    metadata: dict[str, Any]
    path: Path | None = None


def default_model_path() -> Path:
    """Where the shipped model lives (``icoil/il/models/default.pt``); env ``ICOIL_IL_MODEL`` overrides."""
    env = os.environ.get("ICOIL_IL_MODEL")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent / "models" / "default.pt"


def save_checkpoint(
    path: str | os.PathLike,
    net: ILNet,
    action_table: ActionTable,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write ``net`` with its config and action table to ``path`` (atomically: temp file + rename).

    ``metadata`` must be JSON-serialisable (it is stored as plain lists, dicts, numbers, strings).
    """
    if net.config.num_classes != action_table.num_classes:
        raise IncompatibleModelError(
            f"network has {net.config.num_classes} outputs, action table {action_table.num_classes} classes"
        )
    try:  # metadata must be plain JSON-like data so weights_only loading accepts it
        plain_meta = json.loads(json.dumps(dict(metadata or {})))
    except (TypeError, ValueError) as exc:
        raise IncompatibleModelError(f"checkpoint metadata must be JSON-serialisable: {exc}") from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "net_config": net.config.to_dict(),
        "action_table": action_table.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "metadata": plain_meta,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike | None = None) -> Checkpoint:
    """Load a checkpoint (default: :func:`default_model_path`) onto the CPU, in eval mode.

    Raises :class:`ModelNotFoundError` when the file is missing and
    :class:`IncompatibleModelError` when it is not a loadable IL checkpoint of this version.
    """
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise ModelNotFoundError(
            f"no IL model at {path}: train one with `icoil train DATASET --out DIR` "
            "and pass --model DIR/best.pt (or set ICOIL_IL_MODEL)"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        raise IncompatibleModelError(f"{path} is not a readable torch checkpoint: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise IncompatibleModelError(f"{path} is not an {CHECKPOINT_FORMAT} file")
    version = payload.get("format_version")
    if version not in READABLE_CHECKPOINT_VERSIONS:
        raise IncompatibleModelError(
            f"{path} has checkpoint format version {version!r}; this code reads versions {READABLE_CHECKPOINT_VERSIONS}"
        )
    try:
        config = ILNetConfig.from_dict(payload["net_config"])
        table = ActionTable.from_dict(payload["action_table"])
        net = ILNet(config)
        net.load_state_dict(payload["state_dict"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError, InvalidActionError) as exc:
        raise IncompatibleModelError(f"{path}: checkpoint does not match the network: {exc}") from exc
    if config.num_classes != table.num_classes:
        raise IncompatibleModelError(
            f"{path}: network has {config.num_classes} outputs, action table {table.num_classes} classes"
        )
    net.eval()
    _LOG.info("loaded IL model %s (%dx%d input, %d state features, %d classes)", path, config.input.height_px,
              config.input.width_px, config.state_dim, config.num_classes)
    return Checkpoint(net=net, config=config, action_table=table, metadata=dict(payload.get("metadata", {})), path=path)
