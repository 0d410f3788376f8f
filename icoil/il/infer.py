"""Fast batch-1 CPU inference for the IL network: BEV image in, action class and probabilities out.

Several execution variants of the same network are offered; they differ only in how PyTorch
runs it, never in the weights:

- ``eager``: ``torch.no_grad()`` and an NCHW-contiguous input (the reference);
- ``inference_mode``: ``torch.inference_mode()`` instead of ``no_grad``;
- ``channels_last``: the weights and the input in channels-last memory format (the HWC uint8
  image is already channels-last, so the input needs no copy before the float cast);
- ``torchscript``: ``torch.jit.trace`` + ``torch.jit.freeze`` (constants folded);
- ``torchscript_channels_last``: the traced, frozen network on channels-last input;
- ``torchscript_optimized`` (and ``..._channels_last``): traced, frozen, then
  ``torch.jit.optimize_for_inference`` (oneDNN convolutions, fused conv + ReLU);
- ``onnxruntime``: the network exported to ONNX in memory, the uint8 HWC image fed straight
  to the graph (permute and cast inside), one intra-op thread (:mod:`icoil.il.ort_backend`).
  Without onnxruntime/onnx, or if the export fails, it logs a warning and runs
  ``torchscript_optimized`` instead (:attr:`ILPolicy.backend` says which runs).

TorchScript is deprecated in recent PyTorch (its warnings are silenced here); if tracing fails
the policy logs a warning and runs the network eagerly, with the same outputs.

``benchmarks/bench_il.py`` measures them; ``DEFAULT_VARIANT`` is the fastest that gives outputs
equal (within float32 rounding: ``allclose`` at atol 1e-5 on the logits, identical argmax) to
``eager``; the tests assert that for every variant. Probabilities are computed in float64 from
the float32 logits (a stable softmax), because HSA takes their entropy.
"""

from __future__ import annotations

import copy
import logging
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from icoil.il.actions import ActionCommand, ActionTable
from icoil.il.errors import ILError, InvalidInputError
from icoil.il.model import Checkpoint, ILNet
from icoil.il.ort_backend import OrtUnavailable, build_ort_runner

__all__ = ["VARIANTS", "DEFAULT_VARIANT", "ILPrediction", "ILPolicy", "softmax64"]

_LOG = logging.getLogger(__name__)

VARIANTS = (
    "eager",
    "inference_mode",
    "channels_last",
    "torchscript",
    "torchscript_channels_last",
    "torchscript_optimized",
    "torchscript_optimized_channels_last",
    "onnxruntime",
)
DEFAULT_VARIANT = "onnxruntime"
_ORT_FALLBACK = "torchscript_optimized"


@dataclass(frozen=True, kw_only=True)
class ILPrediction:
    """One IL output: the argmax class, its command and the full probability vector (float64, M)."""

    action_index: int
    command: ActionCommand
    probabilities: np.ndarray


def softmax64(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax in float64 (stable: max subtracted); accepts shape (M,) or (N, M)."""
    z = np.asarray(logits, dtype=np.float64)
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class ILPolicy:
    """The IL network ready for batch-1 CPU inference in one of :data:`VARIANTS`.

    ``num_threads`` (if given) calls ``torch.set_num_threads``, which is process-wide: the IL
    node passes 1 so inference stays on one core. The network is copied; the checkpoint's
    ``net`` is not modified.
    """

    def __init__(self, checkpoint: Checkpoint, *, variant: str = DEFAULT_VARIANT, num_threads: int | None = None) -> None:
        if variant not in VARIANTS:
            raise ILError(f"unknown inference variant {variant!r}; choose one of {VARIANTS}")
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))
        self.variant = variant
        self.action_table: ActionTable = checkpoint.action_table
        self.spec = checkpoint.config.input
        #: K, the length of the state vector :meth:`predict` needs (0: image only, the paper's)
        self.state_dim = checkpoint.config.state_dim
        self.state_features = checkpoint.config.state_features
        self._hwc = tuple(self.spec.hwc)
        net: ILNet = copy.deepcopy(checkpoint.net).eval().cpu()
        for p in net.parameters():
            p.requires_grad_(False)
        self._ort = None
        if variant == "onnxruntime":
            try:
                self._ort = build_ort_runner(net, self._hwc, self.state_dim)
            except OrtUnavailable as exc:
                _LOG.warning("%s; running %s instead", exc, _ORT_FALLBACK)
                variant = _ORT_FALLBACK
        #: the variant that actually runs (``variant`` unless onnxruntime fell back)
        self.backend = variant
        self._channels_last = variant.endswith("channels_last")
        if self._channels_last:
            net = net.to(memory_format=torch.channels_last)
        self._fn = self._script(net, variant) if variant.startswith("torchscript") else net
        self._grad_ctx = torch.no_grad if variant == "eager" else torch.inference_mode

    def _script(self, net: ILNet, variant: str):
        """Trace and freeze ``net``; on failure (TorchScript is deprecated) fall back to eager."""
        example = (self._to_tensor(np.zeros((1, *self.spec.hwc), dtype=np.uint8)),)
        if self.state_dim:
            example += (torch.zeros((1, self.state_dim), dtype=torch.float32),)
        try:
            with warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore", DeprecationWarning)
                fn = torch.jit.freeze(torch.jit.trace(net, example, check_trace=False).eval())
                if "optimized" in variant:
                    fn = torch.jit.optimize_for_inference(fn)
                for _ in range(3):  # the profiling executor specialises on the first calls
                    fn(*example)
            return fn
        except Exception as exc:  # noqa: BLE001 - any tracing failure leaves the eager network usable
            _LOG.warning("TorchScript unavailable (%s); running %s eagerly", exc, variant)
            self.backend = "eager"
            return net

    def _to_tensor(self, batch_hwc: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(batch_hwc).permute(0, 3, 1, 2)  # N x C x H x W view, channels-last memory
        if not self._channels_last:
            x = x.contiguous()
        return x.to(torch.float32)

    def _check(self, bev: np.ndarray, batched: bool) -> np.ndarray:
        if (not batched and type(bev) is np.ndarray and bev.dtype == np.uint8 and bev.shape == self._hwc
                and bev.flags.c_contiguous):
            return bev  # the fast path of every control frame
        if not isinstance(bev, np.ndarray) or bev.dtype != np.uint8:
            raise InvalidInputError(f"BEV must be a uint8 numpy array, got {type(bev).__name__} "
                                    f"{getattr(bev, 'dtype', '')}")
        want = self.spec.hwc
        shape = bev.shape[1:] if batched else bev.shape
        if tuple(shape) != want or (batched and bev.ndim != 4):
            raise InvalidInputError(f"BEV shape {bev.shape} does not match the model input "
                                    f"{'N x ' if batched else ''}{want[0]} x {want[1]} x {want[2]}")
        return bev if bev.flags.c_contiguous else np.ascontiguousarray(bev)

    def _check_state(self, state, n: int) -> np.ndarray | None:
        if not self.state_dim:
            if state is not None and np.size(state):
                raise InvalidInputError("this IL model takes the image only; got a state vector")
            return None
        if state is None:
            raise InvalidInputError(f"this IL model needs the state {self.state_features}")
        s = np.ascontiguousarray(state, dtype=np.float32).reshape(n, -1) if np.size(state) == n * self.state_dim else None
        if s is None or not np.all(np.isfinite(s)):
            raise InvalidInputError(f"state must be {n} x {self.state_dim} finite values ({', '.join(self.state_features)}), "
                                    f"got {np.shape(state)}")
        return s

    def _run(self, bevs: np.ndarray, states: np.ndarray | None) -> np.ndarray:
        """The network's logits (a view of torch's output for the torch variants: copy to keep)."""
        if self._ort is not None:
            return self._ort(bevs, states)
        args = (self._to_tensor(bevs),) + (() if states is None else (torch.from_numpy(states),))
        with self._grad_ctx():
            return self._fn(*args).numpy()

    def logits(self, bevs: np.ndarray, states: np.ndarray | None = None) -> np.ndarray:
        """Float32 logits N x M for a uint8 batch N x H x W x C (and its states N x K, if the model takes them)."""
        bevs = self._check(bevs, batched=True)
        return np.array(self._run(bevs, self._check_state(states, bevs.shape[0])), copy=True)

    def predict(self, bev: np.ndarray, state: np.ndarray | None = None) -> ILPrediction:
        """Classify one uint8 BEV image H x W x C (RGB, ego-centred), with its state vector
        (:mod:`icoil.il.state`) if the model takes one."""
        bev = self._check(bev, batched=False)
        logits = self._run(bev[None], self._check_state(state, 1))[0]
        probs = softmax64(logits)
        index = int(np.argmax(probs))
        return ILPrediction(action_index=index, command=self.action_table.decode(index), probabilities=probs)
