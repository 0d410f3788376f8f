"""The IL network on ONNX Runtime: batch-1 CPU inference with no thread pool and no float copy.

:func:`build_ort_runner` exports the (eval-mode) :class:`~icoil.il.model.ILNet` to ONNX in
memory, wrapped so the graph itself takes the uint8 N x H x W x C image (the HWC -> CHW
permute and the float cast are graph nodes), and opens an ``onnxruntime.InferenceSession`` on
the CPU with one intra-op thread (ORT then runs every operator in the calling thread: no pool
wake-ups), sequential execution and all graph optimisations. The weights are the checkpoint's;
nothing is written to disk. The logits equal eager PyTorch's within float32 rounding
(measured max abs difference about 2e-6; tests assert 1e-5 and the same argmax).

Measured here (``benchmarks/bench_il.py``), ORT runs the default 64 x 64 network in about
170 us against about 415 us for the frozen, optimised TorchScript graph on one core.

``onnxruntime`` (and ``onnx``, which ``torch.onnx.export`` needs to write the model) are
imported lazily; :class:`OrtUnavailable` says why the backend cannot be used, and
:class:`~icoil.il.infer.ILPolicy` then falls back to TorchScript.
"""

from __future__ import annotations

import io
import logging
import warnings

import numpy as np
import torch

__all__ = ["OrtUnavailable", "OrtRunner", "build_ort_runner"]

_LOG = logging.getLogger(__name__)
_OPSET = 17


class OrtUnavailable(RuntimeError):
    """ONNX Runtime (or the ONNX exporter) is missing or failed on this network."""


class _Uint8NHWC(torch.nn.Module):
    """uint8 N x H x W x C in, the network's logits out (the permute and cast inside the graph)."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        return self.net(bev.permute(0, 3, 1, 2).to(torch.float32))


class _Uint8NHWCState(_Uint8NHWC):
    """The same with the state vector N x K (float32) as a second input."""

    def forward(self, bev: torch.Tensor, state: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return self.net(bev.permute(0, 3, 1, 2).to(torch.float32), state)


class OrtRunner:
    """A callable: uint8 C-contiguous N x H x W x C numpy array [, float32 N x K state] ->
    float32 logits N x M (numpy)."""

    def __init__(self, session, input_name: str, output_name: str, state_name: str | None = None) -> None:
        self._session = session
        self._input = input_name
        self._state = state_name
        self._outputs = [output_name]

    def __call__(self, bev_nhwc: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
        if self._state is None:
            return self._session.run(self._outputs, {self._input: bev_nhwc})[0]
        return self._session.run(self._outputs, {self._input: bev_nhwc, self._state: state})[0]


def build_ort_runner(net: torch.nn.Module, hwc: tuple[int, int, int], state_dim: int = 0) -> OrtRunner:
    """Export ``net`` (eval mode, on the CPU) for uint8 input of shape (N, *hwc) (and, with
    ``state_dim`` > 0, a float32 state N x state_dim) and open a session.

    The batch dimension is dynamic. Raises :class:`OrtUnavailable` when onnxruntime or onnx is
    not installed or the export fails.
    """
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise OrtUnavailable(f"onnxruntime is not installed ({exc})") from exc
    buf = io.BytesIO()
    example: tuple = (torch.zeros((1, *hwc), dtype=torch.uint8),)
    names, axes = ["bev"], {"bev": {0: "n"}, "logits": {0: "n"}}
    wrapper = _Uint8NHWC(net.eval())
    if state_dim:
        example += (torch.zeros((1, state_dim), dtype=torch.float32),)
        names.append("state")
        axes["state"] = {0: "n"}
        wrapper = _Uint8NHWCState(net.eval())
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(wrapper, example, buf, dynamo=False, opset_version=_OPSET,
                              input_names=names, output_names=["logits"], dynamic_axes=axes)
    except Exception as exc:  # noqa: BLE001 - missing `onnx`, or an operator the exporter refuses
        raise OrtUnavailable(f"ONNX export failed ({type(exc).__name__}: {exc})") from exc
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - an ORT build that cannot load the graph
        raise OrtUnavailable(f"ONNX Runtime cannot load the network ({exc})") from exc
    _LOG.debug("ONNX Runtime %s session ready (opset %d, input %s)", ort.__version__, _OPSET, hwc)
    return OrtRunner(session, "bev", "logits", "state" if state_dim else None)
