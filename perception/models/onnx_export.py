"""A network as ONNX: exported from the module the torch path runs, cached next to its checkpoint.

What the ONNX graph computes is what ``perception/cnn.py`` runs with torch, and nothing else:

- the module with :func:`common.fold_batchnorm` applied, exported from a deep copy in eval mode
  (the legacy exporter restores the exported module's training flag recursively afterwards, so
  exporting a wrapper left in training mode would switch the live network's batchnorms to batch
  statistics; the copy keeps the live network out of it);
- input ``x``: (N, 3, H, W) float32 from :func:`common.preprocess`, N dynamic (stage 2 batches the car
  crop with the focus windows); output ``y``: (N, C, h, w) float32 - segmentation logits (without
  the checkpoint's ``logit_bias``: the caller adds it, as for torch), or the keypoint hourglass's
  last stack of heatmaps (the only one inference decodes);
- an export is only returned once ONNX Runtime reproduces the module on a seeded random batch of 2
  (max |difference| <= ``TOLERANCE`` x max(1, max |output|)), and the tracer's warnings are errors:
  a module whose ``forward`` leaves torch (numpy, Python branches on values) would otherwise be
  frozen into a graph that silently computes something else.

The cache (:func:`onnx_bytes`): ``<checkpoint folder>/onnx/<key>.onnx`` with ``key`` the sha256 of the
checkpoint's bytes, of the network code (every ``perception/models/*.py``) and of
``EXPORT_VERSION``, so a retrained ``best.pt`` or a changed ``forward`` never runs a stale graph. Files
are written to a temporary name and renamed (two perception workers may export at once); a folder
that cannot be written just means exporting again next time.
"""

from __future__ import annotations

import copy
import hashlib
import io
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from .common import fold_batchnorm

EXPORT_VERSION = "1"  # bump when what is exported changes without the code under perception/models changing
OPSET = 17
TOLERANCE = 1e-3
CACHE_DIR = "onnx"
_MODELS_DIR = Path(__file__).resolve().parent


class _LastStack(nn.Module):
    """The hourglass's last stack of heatmaps: (N, K, H/4, W/4)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x):
        return self.model(x)[-1]


def export_onnx(model: nn.Module, input_wh: tuple[int, int], keypoints: bool) -> bytes:
    """The serialised ONNX model of ``model`` (folded, eval) for (N, 3, h, w) inputs; ``model`` is not changed.
    ValueError when ONNX Runtime does not reproduce it."""
    module = fold_batchnorm(copy.deepcopy(model))
    module = (_LastStack(module) if keypoints else module).eval()
    w, h = input_wh
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the legacy (TorchScript) exporter's deprecation notice
        warnings.simplefilter("error", torch.jit.TracerWarning)
        # dynamo=False: the legacy exporter works offline with torch and onnx alone (the dynamo one needs onnxscript).
        torch.onnx.export(module, (torch.zeros(1, 3, h, w),), buffer, input_names=["x"], output_names=["y"],
                          dynamic_axes={"x": {0: "n"}, "y": {0: "n"}}, opset_version=OPSET, dynamo=False)
    _check(buffer.getvalue(), module, input_wh)
    return buffer.getvalue()


def _check(onnx_model: bytes, module: nn.Module, input_wh: tuple[int, int]) -> None:
    import onnxruntime as ort

    x = torch.randn(2, 3, input_wh[1], input_wh[0], generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        want = module(x).numpy()
    got = ort.InferenceSession(onnx_model, providers=["CPUExecutionProvider"]).run(None, {"x": x.numpy()})[0]
    scale = max(1.0, float(abs(want).max()))
    if got.shape != want.shape or float(abs(got - want).max()) > TOLERANCE * scale:
        raise ValueError(f"the ONNX export does not reproduce the module (output {got.shape} vs {want.shape}, max "
                         f"|difference| {float(abs(got - want).max()) if got.shape == want.shape else 'n/a'})")


def cache_key(checkpoint: str | Path) -> str:
    """sha256 (hex, 16 digits) of the checkpoint's bytes, the network code and ``EXPORT_VERSION``."""
    digest = hashlib.sha256(Path(checkpoint).read_bytes())
    for source in sorted(_MODELS_DIR.glob("*.py")):
        digest.update(source.name.encode() + b"\0" + source.read_bytes())
    digest.update(f"export {EXPORT_VERSION} opset {OPSET}".encode())
    return digest.hexdigest()[:16]


def cache_path(checkpoint: str | Path) -> Path:
    return Path(checkpoint).parent / CACHE_DIR / f"{cache_key(checkpoint)}.onnx"


def onnx_bytes(model: nn.Module, input_wh: tuple[int, int], keypoints: bool, checkpoint: str | Path | None) -> bytes:
    """The ONNX model of ``model``: from the cache when ``checkpoint`` (the file ``model`` was loaded from)
    has a current export, else exported (and cached when there is a checkpoint; older exports removed)."""
    if checkpoint is None or not Path(checkpoint).is_file():
        return export_onnx(model, input_wh, keypoints)
    path = cache_path(checkpoint)
    if path.is_file():
        return path.read_bytes()
    data = export_onnx(model, input_wh, keypoints)
    try:
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
        for old in path.parent.glob("*.onnx"):
            if old != path:
                old.unlink(missing_ok=True)
    except OSError:
        pass  # a read-only weights folder: export again next time
    return data
