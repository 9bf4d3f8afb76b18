"""Ground-truth ("oracle") perception: the simulator's true labels and keypoints, with optional noise.

It comes from the simulator (with optional noise), so control is tested apart from
the CNNs (docs/design.md "Seams"). For each frame the oracle asks a ``TruthProvider`` for the TRUE instance
labels and keypoint pixels + visibility of that frame, then applies
``OracleNoise``:

- keypoint pixel noise: i.i.d. Gaussian, ``keypoint_px_std`` per axis, on visible keypoints;
- mask noise: the car silhouette and every part mask are dilated (k > 0) or eroded
  (k < 0) by an independent integer k uniform in ``[-mask_erode_dilate_px, +...]`` px;
- dropped detections: with ``drop_prob`` the whole frame detects nothing; with
  ``part_drop_prob`` each part instance (not the body) is missed: its pixels read as
  body and its keypoints get confidence 0.

Confidence is 1 for a detected (visible, not dropped) keypoint and 0 otherwise;
undetected keypoints are NaN pixels. The car box comes from the noisy mask.
Latency is not slept here: the runner delivers a result ``latency_s`` after the
frame's capture (``available_at_s``). Noise is drawn from
``default_rng([seed, frame_index])``: the same frame gets the same noise
whatever frames came before (lockstep runs stay reproducible when frames drop).

This module never imports ``sitl``: providers live in ``sitl.render.truth_stream``
(lockstep, in-process) and ``app.truth_client`` (the simulator's truth stream).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from .types import Detections

BODY_ID = 1  # instance id of the car body (config/categories/car.yaml)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The true labels and keypoints of one frame, as rendered at the frame's true camera pose."""

    instance_labels: np.ndarray  # (H, W) uint8 instance ids
    keypoints_px: np.ndarray  # (K, 2) pixels; NaN behind the camera
    keypoint_visible: np.ndarray  # (K,) bool


class TruthProvider(Protocol):
    """Ground truth of the frame ``frame_index`` captured at ``stamp_s``; None when it is not available."""

    def truth(self, frame_index: int, stamp_s: float) -> GroundTruth | None: ...


@dataclass(frozen=True)
class OracleNoise:
    keypoint_px_std: float = 0.0
    mask_erode_dilate_px: int = 0
    drop_prob: float = 0.0  # probability that a frame detects nothing
    part_drop_prob: float = 0.0  # per part instance and frame
    latency_s: float = 0.0
    seed: int = 0

    def __post_init__(self):
        checks = {"keypoint_px_std": self.keypoint_px_std >= 0, "mask_erode_dilate_px": self.mask_erode_dilate_px >= 0,
                  "drop_prob": 0 <= self.drop_prob <= 1, "part_drop_prob": 0 <= self.part_drop_prob <= 1,
                  "latency_s": self.latency_s >= 0}
        for key, ok in checks.items():
            if not ok:
                raise ValueError(f"OracleNoise.{key}: {getattr(self, key)!r} is out of range")
        if int(self.mask_erode_dilate_px) != self.mask_erode_dilate_px:
            raise ValueError(f"OracleNoise.mask_erode_dilate_px: {self.mask_erode_dilate_px!r} is not whole pixels")


class OraclePerception:
    """``perception.types.Perception`` from ground truth. ``category`` is the car category
    (``instance_names`` and ``keypoint_instance_ids()``, as ``config.category.Category`` has)."""

    # It reads the simulator's truth for the frame, never its pixels (only the image's shape): a
    # lockstep run need not render a frame the oracle alone looks at (sitl.physics.world.CameraFrame).
    reads_pixels = False

    def __init__(self, truth_provider: TruthProvider, category, noise: OracleNoise = OracleNoise()):
        self.provider = truth_provider
        self.instance_names = tuple(category.instance_names)
        self.keypoint_instance = np.asarray(category.keypoint_instance_ids(), dtype=int)
        self.noise = noise
        self.frames_without_truth = 0

    @property
    def latency_s(self) -> float:
        return self.noise.latency_s

    def available_at_s(self, stamp_s: float) -> float:
        """When the runner may hand this frame's detections to the mission."""
        return stamp_s + self.noise.latency_s

    def process(self, image_rgb: np.ndarray, stamp_s: float, frame_index: int) -> Detections:
        t0 = time.perf_counter()
        h, w = image_rgb.shape[:2]
        gt = self.provider.truth(frame_index, stamp_s)
        rng = np.random.default_rng([self.noise.seed, frame_index])
        if gt is None:
            self.frames_without_truth += 1
            return self._nothing(frame_index, stamp_s, (w, h), t0)
        if gt.instance_labels.shape != (h, w):
            raise ValueError(f"oracle: truth labels {gt.instance_labels.shape} do not match frame {frame_index} "
                             f"of {(h, w)} (rows, cols)")
        if len(gt.keypoints_px) != len(self.keypoint_instance):
            raise ValueError(f"oracle: truth has {len(gt.keypoints_px)} keypoints, the category "
                             f"{len(self.keypoint_instance)}")
        if rng.random() < self.noise.drop_prob:
            return self._nothing(frame_index, stamp_s, (w, h), t0)
        dropped = self._dropped_parts(rng)
        labels = self._noisy_labels(gt.instance_labels, dropped, rng)
        uv, conf = self._noisy_keypoints(gt, dropped, rng)
        present = np.unique(labels)
        return Detections(frame_index, stamp_s, (w, h), labels, uv, conf, car_box_px=car_box_px(labels),
                          instance_conf={self.instance_names[i]: 1.0 for i in present if i > 0},
                          timings_ms={"oracle": 1e3 * (time.perf_counter() - t0)})

    def close(self) -> None:
        pass

    # --- noise ---------------------------------------------------------------------------

    def _dropped_parts(self, rng: np.random.Generator) -> set[int]:
        parts = range(BODY_ID + 1, len(self.instance_names))
        draws = rng.random(len(parts))  # drawn for every part, present or not: stable streams
        return {i for i, u in zip(parts, draws) if u < self.noise.part_drop_prob}

    def _noisy_labels(self, labels: np.ndarray, dropped: set[int], rng: np.random.Generator) -> np.ndarray:
        m = int(self.noise.mask_erode_dilate_px)
        n = len(self.instance_names)
        ks = rng.integers(-m, m + 1, size=n) if m > 0 else np.zeros(n, int)
        if m == 0 and not dropped:
            return labels.copy()
        car = morph(labels > 0, int(ks[0]))
        out = np.where(car, BODY_ID, 0).astype(np.uint8)
        for i in np.unique(labels):
            if i <= BODY_ID or i in dropped:
                continue
            out[morph(labels == i, int(ks[i])) & car] = i
        return out

    def _noisy_keypoints(self, gt: GroundTruth, dropped: set[int], rng: np.random.Generator):
        k = len(gt.keypoints_px)
        noise = rng.normal(0.0, 1.0, size=(k, 2)) * self.noise.keypoint_px_std
        detected = np.asarray(gt.keypoint_visible, bool) & ~np.isin(self.keypoint_instance, list(dropped))
        uv = np.where(detected[:, None], np.asarray(gt.keypoints_px, float) + noise, np.nan)
        return uv, detected.astype(float)

    def _nothing(self, frame_index: int, stamp_s: float, size: tuple[int, int], t0: float) -> Detections:
        w, h = size
        k = len(self.keypoint_instance)
        return Detections(frame_index, stamp_s, size, np.zeros((h, w), np.uint8), np.full((k, 2), np.nan),
                          np.zeros(k), timings_ms={"oracle": 1e3 * (time.perf_counter() - t0)})


def morph(mask: np.ndarray, k_px: int) -> np.ndarray:
    """Dilate (``k_px`` > 0) or erode (< 0) a boolean mask with a (2|k|+1)-px elliptic kernel."""
    if k_px == 0:
        return mask.copy()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(k_px) + 1, 2 * abs(k_px) + 1))
    op = cv2.dilate if k_px > 0 else cv2.erode
    return op(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)


def car_box_px(labels: np.ndarray) -> tuple[float, float, float, float] | None:
    """(x0, y0, x1, y1) pixel edges of the car's mask (labels > 0); None when there is no car."""
    ys, xs = np.nonzero(labels > 0)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)

