"""Who runs the networks of the CNN perception: torch or ONNX Runtime (``backend`` in config/perception.yaml).

A runner maps the preprocessed input (N, 3, H, W) float32 (``models.common.preprocess``) to the
network's output (N, C, h, w) as a torch tensor: segmentation logits without the checkpoint's
``logit_bias``, or the keypoint hourglass's last stack of heatmaps. Both backends run the same
folded network (``models.onnx_export``), so they differ only by float rounding (max |difference|
~1e-6 on the lite networks' logits and heatmaps).

- ``torch``: the reference, training's own code; runs any ``nn.Module`` (also test stand-ins that
  cannot be exported). Threads: ``torch.set_num_threads`` (``CnnPerception``).
- ``onnxruntime``: each network exported to ONNX (cached next to its checkpoint) and run by one
  ``InferenceSession``: ``intra_op_num_threads`` = the configured threads, one inter-op thread,
  sequential execution, all graph optimisations; with more than one thread the pool does not spin
  (config/perception.yaml: spinning threads fight the simulator for 2 shared cores).
  Measured on the shipped lite networks, 1 thread, interleaved 300 x on a loaded 2-core machine:
  stage 1 (160x120) 8.0 -> 1.3 ms, keypoints (128) 26.0 -> 8.7 ms, stage 2 (192) 23.2 -> 8.9 ms.
"""

from __future__ import annotations

from typing import Callable

import torch

from .models.bundle import Network
from .models.onnx_export import onnx_bytes

Runner = Callable[[torch.Tensor], torch.Tensor]
BACKENDS = ("torch", "onnxruntime")


class BackendUnavailable(ValueError):
    """The configured backend cannot run here (its package is missing, a network does not export)."""


def make_runner(net: Network, backend: str, threads: int, keypoints: bool, name: str = "network") -> Runner:
    """The runner of ``net`` (folded, eval) under ``backend``; ``name`` (e.g. "keypoints") is for errors."""
    if backend == "torch":
        return _torch_runner(net, keypoints)
    if backend == "onnxruntime":
        return _ort_runner(net, threads, keypoints, name)
    raise ValueError(f"backend: must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")


def _torch_runner(net: Network, keypoints: bool) -> Runner:
    model = net.model.to(memory_format=torch.channels_last)

    def run(x: torch.Tensor) -> torch.Tensor:
        y = model(x.contiguous(memory_format=torch.channels_last))
        return y[-1] if keypoints else y

    return run


def _ort_runner(net: Network, threads: int, keypoints: bool, name: str) -> Runner:
    try:
        import onnxruntime as ort
    except ImportError:
        raise BackendUnavailable("backend: onnxruntime: the onnxruntime package is not installed (`pip install "
                                 "onnxruntime onnx`), or set backend: torch in config/perception.yaml") from None
    source = None if net.source == "random" else net.source
    try:
        model = onnx_bytes(net.model, net.input_size, keypoints, source)
    except Exception as exc:  # an unexportable module (a stand-in), or the onnx package missing
        raise BackendUnavailable(f"backend: onnxruntime: could not export the {name} network ({net.source}) to ONNX "
                                 f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                                 "set backend: torch in config/perception.yaml") from None
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads > 1:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])

    def run(x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(session.run(None, {"x": x.numpy()})[0])

    return run
