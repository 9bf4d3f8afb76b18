"""The three networks of the CNN perception, loaded together (trained) or built untrained (benchmarks).

Trained weights live in one folder per arch, one sub-folder per network, as
``mavinspect train`` writes them (``--out`` that sub-folder; ``best.pt`` is used):

    weights/lite/keypoints/best.pt              mavinspect train keypoints --arch lite ...
    weights/lite/segmentation-stage1/best.pt    mavinspect train segmentation --stage 1 --arch lite ...
    weights/lite/segmentation-stage2/best.pt    mavinspect train segmentation --stage 2 --arch lite ...
    weights/lite/segmentation-focus/best.pt     optional: a stage 2 for the focus windows only
                                                (mavinspect train segmentation --stage 2 --focus-fraction ...)

Without ``segmentation-focus`` the focus windows (perception/focus.py) go through stage 2 itself.
A network of the lite size has too little capacity for both: stage 2 fine-tuned with half its
samples cut as windows lost 0.037 of held-out mean part IoU on whole-car views (0.732 -> 0.695)
while it gained on close mirrors, so the windows get their own copy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from .checkpoint import load_checkpoint, model_from_checkpoint
from .factory import KIND_KEYPOINTS, KIND_SEGMENTATION, build_keypoint_net, build_segmenter, default_input_size

NETWORKS = {  # sub-folder: (kind, stage, what it does)
    "keypoints": (KIND_KEYPOINTS, 2, "keypoints on the car crop"),
    "segmentation-stage1": (KIND_SEGMENTATION, 1, "the car on the full frame (cascade stage 1)"),
    "segmentation-stage2": (KIND_SEGMENTATION, 2, "parts on the car crop (cascade stage 2)"),
}
OPTIONAL_NETWORKS = {"segmentation-focus": (KIND_SEGMENTATION, 2, "parts on the focus windows (perception/focus.py)")}
CHECKPOINT_NAME = "best.pt"


class MissingWeightsError(FileNotFoundError):
    """A trained network is not where the configuration says; the message says how to train it."""


@dataclass(frozen=True, eq=False)
class Network:
    """One network in eval mode, what it outputs, its input size, and inference-time extras."""

    model: nn.Module
    names: tuple[str, ...]
    input_size: tuple[int, int]  # (width_px, height_px)
    pad_frac: float | None = None  # the crop padding it was trained with (crop networks)
    logit_bias: torch.Tensor | None = None  # (C,) added to segmentation logits (undoes class weighting)
    source: str = "random"  # the checkpoint path, or "random"


@dataclass(frozen=True, eq=False)
class NetworkBundle:
    keypoints: Network
    car: Network  # stage 1
    parts: Network  # stage 2
    arch: str = "lite"
    weights: str = "random"  # "trained" or "random"
    extra: dict = field(default_factory=dict)
    focus: Network | None = None  # stage 2 of the focus windows; None: ``parts`` runs them too


def check_weights(weights_dir: str | Path, arch: str) -> dict[str, Path]:
    """The checkpoint path of each network under ``weights_dir``; MissingWeightsError names a missing one."""
    weights_dir = Path(weights_dir)
    paths = {}
    for sub, (kind, stage, what) in NETWORKS.items():
        path = weights_dir / sub / CHECKPOINT_NAME
        if not path.is_file():
            stage_opt = f" --stage {stage}" if kind == KIND_SEGMENTATION else ""
            raise MissingWeightsError(
                f"{path}: no trained weights for {what} ({arch}); train them with `mavinspect train {kind}"
                f"{stage_opt} --arch {arch} --data DATASET_DIR --out {weights_dir / sub}` (a dataset comes from "
                f"`mavinspect dataset synth --out DATASET_DIR`), or set weights_dir in config/perception.yaml")
        paths[sub] = path
    return paths


def load_bundle(weights_dir: str | Path, arch: str) -> NetworkBundle:
    """The three trained networks under ``weights_dir`` (a missing one raises MissingWeightsError),
    and the optional focus-window network when its folder holds one."""
    paths = check_weights(weights_dir, arch)
    for sub in OPTIONAL_NETWORKS:
        if (Path(weights_dir) / sub / CHECKPOINT_NAME).is_file():
            paths[sub] = Path(weights_dir) / sub / CHECKPOINT_NAME
    nets = {}
    for sub, path in paths.items():
        kind, stage, what = {**NETWORKS, **OPTIONAL_NETWORKS}[sub]
        ckpt = load_checkpoint(path)
        if ckpt["kind"] != kind or ckpt["meta"].get("stage", stage) != stage or ckpt["arch"] != arch:
            raise ValueError(f"{path}: holds a {ckpt['arch']} {ckpt['kind']} network of stage "
                             f"{ckpt['meta'].get('stage')}, expected {arch} {kind} of stage {stage} ({what})")
        bias = ckpt["meta"].get("logit_bias")
        nets[sub] = Network(model_from_checkpoint(ckpt, str(path)), tuple(ckpt["names"]), tuple(ckpt["input_size"]),
                            ckpt["meta"].get("pad_frac"), None if bias is None else torch.tensor(bias), str(path))
    return NetworkBundle(nets["keypoints"], nets["segmentation-stage1"], nets["segmentation-stage2"], arch, "trained",
                         focus=nets.get("segmentation-focus"))


def random_bundle(arch: str, keypoint_names: tuple[str, ...], class_names: tuple[str, ...], seed: int = 0,
                  car_classes: tuple[str, ...] = ("background", "car")) -> NetworkBundle:
    """Untrained networks of ``arch`` at their default input sizes (timing only: outputs are noise)."""
    torch.manual_seed(seed)
    kp = Network(build_keypoint_net(arch, len(keypoint_names)).eval(), tuple(keypoint_names),
                 default_input_size(KIND_KEYPOINTS, arch))
    car = Network(build_segmenter(arch, len(car_classes)).eval(), tuple(car_classes),
                  default_input_size(KIND_SEGMENTATION, arch, 1))
    parts = Network(build_segmenter(arch, len(class_names)).eval(), tuple(class_names),
                    default_input_size(KIND_SEGMENTATION, arch, 2))
    return NetworkBundle(kp, car, parts, arch, "random")
