"""Network checkpoints: one file per trained network, readable without the training code.

A checkpoint is a ``torch.save``-d dict of plain data (loaded with ``weights_only=True``):

| key | meaning |
| --- | --- |
| ``arch`` | ``"lite"`` or ``"paper"`` (``factory.ARCHS``) |
| ``kind`` | ``"keypoints"`` or ``"segmentation"`` |
| ``num_outputs`` | keypoints K, or classes C |
| ``names`` | the K keypoint names, or the C class names (``names[0] == "background"``) |
| ``input_size`` | ``[width_px, height_px]`` the network was trained at |
| ``state_dict`` | the weights (a DDP ``module.`` prefix is removed on save) |
| ``meta`` | free plain data: ``stage`` (1: car on the full frame, 2: parts on the crop), epoch, metrics, command... |
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .factory import ARCHS, KIND_KEYPOINTS, KIND_SEGMENTATION, build_keypoint_net, build_segmenter

KEYS = ("arch", "kind", "num_outputs", "names", "input_size", "state_dict", "meta")


def save_checkpoint(path: str | Path, model: nn.Module, *, arch: str, kind: str, names: list[str] | tuple[str, ...],
                    input_size: tuple[int, int], meta: dict[str, Any] | None = None) -> Path:
    """Write ``model``'s weights and what rebuilds it to ``path`` (atomically: temp file, then rename)."""
    model = getattr(model, "module", model)  # DistributedDataParallel wraps the model
    ckpt = {"arch": arch, "kind": kind, "num_outputs": len(names), "names": list(names),
            "input_size": [int(input_size[0]), int(input_size[1])],
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "meta": dict(meta or {})}
    _validate(ckpt, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint dict at ``path``, checked; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle/zip errors of a damaged or foreign file
        raise ValueError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    _validate(ckpt, str(path))
    return ckpt


def model_from_checkpoint(ckpt: dict[str, Any], source: str = "<checkpoint>") -> nn.Module:
    """The network a checkpoint describes, with its weights loaded, in eval mode."""
    build = build_keypoint_net if ckpt["kind"] == KIND_KEYPOINTS else build_segmenter
    options = dict(ckpt["meta"].get("net_options") or {})  # e.g. {"fine_skip": True}; {} for older files
    try:
        model = build(ckpt["arch"], ckpt["num_outputs"], **options)
    except TypeError as exc:
        raise ValueError(f"{source}: meta.net_options {options} do not fit a {ckpt['kind']} network: {exc}") from None
    state = {k.removeprefix("module."): v for k, v in ckpt["state_dict"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(f"{source}: weights do not fit a {ckpt['arch']} {ckpt['kind']} network: "
                         f"{str(exc).splitlines()[0]}") from None
    return model.eval()


def _validate(ckpt: Any, source: str) -> None:
    if not isinstance(ckpt, dict):
        raise ValueError(f"{source}: checkpoint is a {type(ckpt).__name__}, expected a dict")
    missing = [k for k in KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"{source}: checkpoint lacks {', '.join(missing)}")
    if ckpt["arch"] not in ARCHS:
        raise ValueError(f"{source}: arch: {ckpt['arch']!r} is not one of {', '.join(ARCHS)}")
    if ckpt["kind"] not in (KIND_KEYPOINTS, KIND_SEGMENTATION):
        raise ValueError(f"{source}: kind: {ckpt['kind']!r} is not 'keypoints' or 'segmentation'")
    if ckpt["num_outputs"] != len(ckpt["names"]):
        raise ValueError(f"{source}: num_outputs {ckpt['num_outputs']} != {len(ckpt['names'])} names")
    size = ckpt["input_size"]
    if len(size) != 2 or not all(isinstance(v, int) and v >= 16 for v in size):
        raise ValueError(f"{source}: input_size: {size!r} is not [width_px, height_px] >= 16")
