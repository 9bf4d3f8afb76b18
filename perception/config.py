"""Typed configuration of the CNN perception (``config/perception.yaml``).

Loaded with ``config.loader`` (unknown keys, wrong types and out-of-range values are
errors naming the file and the key). Network input sizes are not here: they travel in
each checkpoint (``input_size``), and ``perception.models.default_input_size`` gives
them for untrained networks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from config.loader import bounded, load_file

from .focus import FocusConfig

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "config" / "perception.yaml"


@dataclass(frozen=True)
class CropConfig:
    """The cascade's car crop (paper sec. 7.1.1): the stage-1 box, padded and squared."""

    pad_frac: float = bounded(0.1, lo=0.0, hi=1.0)
    # Fewer car pixels than this (at the stage-1 input size) means "no car in the frame".
    min_car_px: int = bounded(20, lo=1)


@dataclass(frozen=True)
class InstanceConfig:
    """Splitting semantic classes into part instances (``perception/instances.py``)."""

    min_keypoint_conf: float = bounded(0.3, lo=0.0, hi=1.0)
    # Connected components smaller than this (pixels of the labelled frame) are noise: read as body.
    min_component_px: int = bounded(12, lo=1)
    # A component further than this (fraction of the car box diagonal) from every keypoint of its
    # class stays unresolved (read as body).
    max_match_dist_frac: float = bounded(0.25, lo=0.0, lo_open=True)
    # Matching cost of an instance's keypoint: + (1 - confidence) x this x the car box diagonal, so of
    # two keypoints on one component the surer wins (a far-side wheel, hidden, is often predicted on
    # the near wheel at a lower confidence).
    conf_cost_frac: float = bounded(0.25, lo=0.0)
    # A keypoint lying on another instance of its part (a hidden wheel's keypoint on the near wheel)
    # gets confidence 0, so the mission does not triangulate it (perception.instances.sibling_doubt).
    doubt_sibling_keypoints: bool = True
    # The masks of ``thin_parts`` (instance names) opened by a disc of ``thin_part_frac`` of their
    # largest inscribed radius: bands thinner than the part, leaked along the edge it sits on, become
    # body (perception/mask_shape.py). 0 or no parts: off.
    thin_part_frac: float = bounded(0.0, lo=0.0, hi=1.0)
    thin_parts: tuple[str, ...] = ()


@dataclass(frozen=True)
class FusionConfig:
    """Multiview log-odds fusion (paper sec. 7.1.3, eq. 8-10; ``perception/fusion.py``)."""

    enabled: bool = True
    # Where the per-pixel class log-probabilities live and the optical flow runs (width, height).
    size_px: tuple[int, int] = bounded((320, 240), lo=16)
    # Fused probabilities are clamped to [p_min, 1]: no class becomes impossible, none certain forever.
    p_min: float = bounded(0.02, lo=1e-6, hi=0.5, lo_open=True)
    dis_preset: Literal["ultrafast", "fast", "medium"] = "ultrafast"
    # Reset (start from the current frame) when the median flow exceeds this fraction of the width,
    # when more than ``max_hole_frac`` of the warped frame has no source pixel, or when the mean
    # absolute grey difference between the warped previous and the current frame exceeds
    # ``scene_change_grey`` (0-255).
    max_median_flow_frac: float = bounded(0.15, lo=0.0, lo_open=True)
    max_hole_frac: float = bounded(0.5, lo=0.0, hi=1.0)
    scene_change_grey: float = bounded(20.0, lo=0.0, lo_open=True)
    # The warped previous belief enters eq. 10 tempered, ``w x log p(j | z_1:t-1)``, with
    # ``w = prior_weight x exp(-(e / photo_sigma)^2)`` (``perception.fusion.prior_weight``):
    # ``prior_weight`` is a forgetting factor (1: eq. 10 as printed, evidence piles up to the clamp;
    # k frames back counts prior_weight^k); ``e`` the mean absolute RGB difference (0-255) between
    # the warped previous image and the current one at the pixel (0 ``photo_sigma``: no check).
    prior_weight: float = bounded(0.5, lo=0.0, hi=1.0)
    photo_sigma: float = bounded(10.0, lo=0.0)


@dataclass(frozen=True)
class PerceptionConfig:
    """What ``CnnPerception`` runs: which network size, its weights, the threads, the stages' knobs."""

    arch: Literal["lite", "paper"] = "lite"
    # Folder of keypoints.pt, car_segmenter.pt (stage 1) and part_segmenter.pt (stage 2); "{arch}"
    # is replaced by the arch; relative paths are relative to the repository root.
    weights_dir: str = "weights/{arch}"
    # torch.set_num_threads for the perception process (and ONNX Runtime's intra-op threads). 1 by default: on 2 cores shared with the app
    # and the simulator, 2 OpenMP threads spin against the other processes (config/perception.yaml
    # has the measurement); 2 pays only on cores the worker owns.
    torch_threads: int = bounded(1, lo=1, hi=256)
    # Who runs the networks (perception/backends.py): "torch" (the reference and training's path; any
    # module) or "onnxruntime" (each network exported to ONNX, cached in an ``onnx`` folder next to its
    # checkpoint and keyed by its hash; torch_threads threads). The shipped config/perception.yaml
    # picks onnxruntime: its networks ran 1.6-2.8x faster at 1 thread, the iteration 1.3x (the YAML has
    # the measurement). The default here stays torch: a PerceptionConfig built in code (stand-in
    # networks in tests) needs no export.
    backend: Literal["torch", "onnxruntime"] = "torch"
    # None: the shipped car category (config/categories/car.yaml).
    category_file: str | None = None
    crop: CropConfig = field(default_factory=CropConfig)
    instances: InstanceConfig = field(default_factory=InstanceConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    focus: FocusConfig = field(default_factory=FocusConfig)
    # Per part class, the networks' mean predicted / true mask area on close-up views of held-out random
    # cars (``per_part_area_ratio`` of ``mavinspect eval-perception``); the detections carry it and
    # Part-IBVS aims at A* x ratio of measured area, so that the true area comes to A* (config has
    # the measurement). Empty: no calibration.
    area_ratio: dict[str, float] = field(default_factory=dict)

    def __post_init__(self):
        for name, ratio in self.area_ratio.items():
            if not 0.2 <= float(ratio) <= 5.0:
                raise ValueError(f"area_ratio.{name}: {ratio!r} is outside [0.2, 5]")

    def weights_path(self, arch: str | None = None) -> Path:
        path = Path(self.weights_dir.replace("{arch}", arch or self.arch))
        return path if path.is_absolute() else REPO_ROOT / path


def load_perception_config(path: str | Path | None = None) -> PerceptionConfig:
    """``config/perception.yaml`` (or ``path``) as a PerceptionConfig."""
    return load_file(PerceptionConfig, DEFAULT_CONFIG if path is None else path)
