"""What perception gives the mission for one frame, and the interface every perception has.

Masks travel as one instance-label image (uint8, ids from the category file
``config/categories/car.yaml``: 0 background, 1 body, 2 window, 3 wheel_lf, ...)
rather than one boolean image per part, so a frame's detections stay small
enough to cross a process boundary at camera rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Detections:
    """Perception output for the frame captured at ``stamp_s``."""

    frame_index: int
    stamp_s: float  # capture time of the frame (source clock), not the time of inference
    image_size: tuple[int, int]  # (width_px, height_px)
    instance_labels: np.ndarray  # (H, W) uint8 instance ids; 0 = background
    keypoints_px: np.ndarray  # (K, 2) pixel coordinates, K = number of category keypoints
    keypoint_conf: np.ndarray  # (K,) in [0, 1]; 0 = not detected
    car_box_px: tuple[float, float, float, float] | None = None  # (x0, y0, x1, y1)
    instance_conf: dict[str, float] = field(default_factory=dict)  # per detected instance
    timings_ms: dict[str, float] = field(default_factory=dict)  # per stage
    # Per class: the perception's mean predicted / true mask area, measured on held-out data (a
    # class not listed: 1). The mission scales a part's target area by it (mission/behaviours.py).
    area_ratio: dict[str, float] = field(default_factory=dict)

    @property
    def car_mask(self) -> np.ndarray:
        return self.instance_labels > 0

    def mask_of(self, instance_id: int) -> np.ndarray:
        return self.instance_labels == instance_id

    def confident_keypoints(self, min_conf: float) -> np.ndarray:
        """Indices of keypoints with confidence at least ``min_conf``."""
        return np.flatnonzero(self.keypoint_conf >= min_conf)


class Perception(Protocol):
    """Turns one RGB frame into Detections. Implementations: the simulator oracle, the CNNs."""

    def process(self, image_rgb: np.ndarray, stamp_s: float, frame_index: int) -> Detections: ...

    def close(self) -> None: ...
