"""The two sizes of each network (docs/design.md "Perception": ``paper`` for a GPU, ``lite`` for the CPU).

``build_keypoint_net(arch, num_keypoints)`` and ``build_segmenter(arch, num_classes)`` are
what training and inference call; :func:`default_input_size` is the input each was
designed for (training writes the size it used into the checkpoint, and inference
reads it from there).

- keypoints: ``paper`` 8 stacks x 256 channels, depth 4, on a 256x256 crop (Newell et al.;
  paper sec. 5.1); ``lite`` 2 stacks x 64 channels, depth 3, on a 128x128 crop.
- segmenter, stage 1 (the full frame): ``paper`` the dilated VGG-16 of table 1 at 376x282
  (the frame's 4:3 at table 1's 376 px); ``lite`` the separable dilated net at 160x120.
- segmenter, stage 2 (the car crop): ``paper`` table 1 at 376x376; ``lite`` at 160x160.
"""

from __future__ import annotations

from typing import Literal

from torch import nn

from .dilated import DilatedVGG16, LiteDilatedNet
from .hourglass import StackedHourglass

Arch = Literal["lite", "paper"]
ARCHS: tuple[str, ...] = ("lite", "paper")
KIND_KEYPOINTS = "keypoints"
KIND_SEGMENTATION = "segmentation"

KEYPOINT_ARCHS = {
    "paper": dict(stacks=8, channels=256, depth=4, stem_channels=64),
    "lite": dict(stacks=2, channels=64, depth=3, stem_channels=32),
}

_INPUT_SIZES = {  # (width_px, height_px)
    ("keypoints", "paper", 2): (256, 256), ("keypoints", "lite", 2): (128, 128),
    ("segmentation", "paper", 1): (376, 282), ("segmentation", "lite", 1): (160, 120),
    ("segmentation", "paper", 2): (376, 376), ("segmentation", "lite", 2): (160, 160),
}


def _check_arch(arch: str) -> None:
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r} (known: {', '.join(ARCHS)})")


def build_keypoint_net(arch: str, num_keypoints: int) -> nn.Module:
    """The stacked hourglass of size ``arch``; forward -> list (one per stack) of (N, K, H/4, W/4)."""
    _check_arch(arch)
    return StackedHourglass(num_keypoints, **KEYPOINT_ARCHS[arch])


def build_segmenter(arch: str, num_classes: int, fine_skip: bool = False, width: int | None = None,
                    stem_channels: int | None = None) -> nn.Module:
    """The dilated segmenter of size ``arch``; forward -> (N, num_classes, H, W) logits.

    ``fine_skip``, ``width`` and ``stem_channels`` (lite only; None: the default 64 and 16): see
    ``LiteDilatedNet``; checkpoints record them in ``meta["net_options"]``."""
    _check_arch(arch)
    if num_classes < 2:
        raise ValueError(f"build_segmenter: num_classes must be >= 2, got {num_classes}")
    if arch == "paper":
        if fine_skip or width is not None or stem_channels is not None:
            raise ValueError("build_segmenter: fine_skip, width and stem_channels are options of the lite "
                             "segmenter only")
        return DilatedVGG16(num_classes)
    sizes = {k: v for k, v in (("width", width), ("stem_channels", stem_channels)) if v is not None}
    return LiteDilatedNet(num_classes, fine_skip=fine_skip, **sizes)


def default_input_size(kind: str, arch: str, stage: int = 2) -> tuple[int, int]:
    """(width_px, height_px) a network was designed for; keypoints always work on the crop (stage 2)."""
    _check_arch(arch)
    key = (kind, arch, 2 if kind == KIND_KEYPOINTS else stage)
    if key not in _INPUT_SIZES:
        raise ValueError(f"no input size for kind {kind!r}, arch {arch!r}, stage {stage!r}")
    return _INPUT_SIZES[key]
