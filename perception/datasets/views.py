"""The three training views of a labelled set (sec. 7.1.1 cascade, sec. 5.1 keypoints).

- :class:`Stage1View`: the full frame at the stage-1 size -> car vs background
  (``classes="car"``) or the semantic classes (``classes="parts"``).
- :class:`Stage2View`: the car cropped from its ground-truth box and rescaled
  -> the semantic part classes at the crop size; optionally (:class:`FocusSampling`) a share
  of the crops are inference's focus windows instead (perception/focus.py).
- :class:`KeypointView`: the same crop -> one Gaussian heatmap per keypoint at
  1/4 of the crop size (``perception.models.heatmap_targets``), with
  per-keypoint weights and visibility.

The crop is inference's (``perception.models.common.square_box`` and
``crop_image``: a square around the box, padded by ``pad_frac``), cut from a box
the augmentation zoomed and shifted, then flipped and rotated. Each item is a
dict of numpy arrays; the image stays uint8 RGB (the collate function applies
``preprocess``). Sample ``i`` of epoch ``e`` of set ``stream`` draws from
``np.random.default_rng([seed, stream, e, i])``: reproducible with any
number of loader workers or DDP ranks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from config.category import Category
from perception.models.common import CropBox, crop_affine, crop_image, square_box
from perception.models.hourglass import heatmap_targets

from .augment import (NO_AUGMENT, AugmentConfig, SpatialDraw, box_to_output, draw_spatial, flip_rotate, jitter_crop,
                      mirror_permutation, photometric, warp_sample)


@dataclass(frozen=True)
class CropConfig:
    """How the car is cut from the frame (as inference does) and which samples are too small to use."""

    pad_frac: float = 0.1
    min_box_px: float = 8.0  # samples whose car box is smaller on its longer side are skipped


@dataclass(frozen=True)
class FocusSampling:
    """Stage-2 samples cut as inference's focus windows (perception/focus.py) instead of car crops.

    Close to the car, inference runs stage 2 on a square of ``window_px`` frame pixels around a
    small part's keypoint as well as on the car crop; a net trained on car crops only has never
    seen such a window. Measured in a lockstep CNN flight: over a mirror covering 3,000-14,000 px
    of the 640x480 frame, such a net gives 0-30 % of them the mirror class. With probability
    ``fraction``, a sample whose car square is at least ``min_downscale`` windows wide becomes a
    window of ``side_frac`` x the image width around one of its visible ``keypoint_ids`` (drawn
    uniformly), then jittered as any crop.

    Inference centres a window on the keypoint network's estimate, not on the true keypoint (on 600
    close-ups of the evaluation cars: median error 10 px, 20 % over 30 px at 640x480), and a net
    trained on windows centred on the truth learns that the part is in the middle: the same network
    on windows 0, 15, 30 and 50 px off the true mirror keypoint gave mirror IoU 0.80, 0.77, 0.65, 0.45.
    So the window's centre is moved off the keypoint by a normal offset of ``centre_jitter_frac`` x its
    side per axis (clipped at 2.5 sigma); 0 centres it on the keypoint.
    """

    fraction: float = 0.0
    keypoint_ids: tuple[int, ...] = ()
    side_frac: float = 0.3  # focus.window_px / camera width: 192 / 640
    min_downscale: float = 2.0  # focus.min_downscale (the window is stage 2's input size)
    centre_jitter_frac: float = 0.0

    def __post_init__(self):
        if not 0 <= self.fraction <= 1:
            raise ValueError(f"--focus-fraction: must be in [0, 1], got {self.fraction!r}")
        if not 0 < self.side_frac <= 1:
            raise ValueError(f"--focus-side-frac: must be in (0, 1], got {self.side_frac!r}")
        if self.fraction > 0 and not self.keypoint_ids:
            raise ValueError("--focus-keypoints: give at least one keypoint for focus windows")
        if not 0 <= self.centre_jitter_frac <= 0.2:
            raise ValueError(f"--focus-jitter: must be in [0, 0.2], got {self.centre_jitter_frac!r}")

    def window(self, rng: np.random.Generator, sample, car_box: CropBox) -> CropBox | None:
        """A window around one of the sample's visible focus keypoints, or None (cut the car crop)."""
        if self.fraction <= 0 or rng.random() >= self.fraction:
            return None
        h, w = sample.image_rgb.shape[:2]
        side = self.side_frac * w
        if car_box.side_px < self.min_downscale * side:
            return None
        uv = sample.keypoints_px
        ids = [i for i in self.keypoint_ids if sample.keypoints_visible[i] and np.isfinite(uv[i]).all()
               and 0 <= uv[i, 0] < w and 0 <= uv[i, 1] < h]
        if not ids:
            return None
        u, v = uv[ids[int(rng.integers(len(ids)))]]
        if self.centre_jitter_frac > 0:
            sigma = self.centre_jitter_frac * side
            du, dv = np.clip(rng.normal(0.0, sigma, 2), -2.5 * sigma, 2.5 * sigma)
            u, v = u + du, v + dv
        return CropBox(float(u) - side / 2, float(v) - side / 2, side)


NO_FOCUS = FocusSampling()


class _View:
    """Common plumbing: the source set, augmentation, seed, epoch and left/right permutations."""

    def __init__(self, source, out_size: tuple[int, int], augment: AugmentConfig = NO_AUGMENT, seed: int = 0,
                 stream: int = 0):
        self.source, self.out_size, self.augment, self.seed = source, tuple(out_size), augment, seed
        self.stream = stream  # tells sets apart when several are trained on together
        self.category: Category = source.category
        self.instance_perm = mirror_permutation(self.category.instance_names)
        self.keypoint_perm = mirror_permutation(self.category.keypoint_names)
        self.lut = self.category.instance_to_class_lut()
        self.epoch = 0
        self.positions = self._usable()

    def _usable(self) -> list[int]:
        return list(range(len(self.source)))

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.positions)

    def rng(self, i: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.stream, self.epoch, self.positions[i]])


class Stage1View(_View):
    """Full frame -> (car vs background | semantic classes) at ``out_size`` (width_px, height_px)."""

    def __init__(self, source, out_size, augment=NO_AUGMENT, seed=0, classes: str = "car", stream: int = 0):
        if classes not in ("car", "parts"):
            raise ValueError(f"stage-1 classes must be 'car' or 'parts', got {classes!r}")
        self.classes = classes
        super().__init__(source, out_size, augment, seed, stream)

    @property
    def class_names(self) -> tuple[str, ...]:
        return ("background", "car") if self.classes == "car" else self.category.classes

    def __getitem__(self, i: int) -> dict:
        s, rng = self.source[self.positions[i]], self.rng(i)
        h, w = s.image_rgb.shape[:2]
        draw = draw_spatial(rng, self.augment, box_to_output((0, 0, w, h), self.out_size), self.out_size)
        img, lab, _ = warp_sample(s.image_rgb, s.instance_labels, None, draw, self.out_size, self.instance_perm)
        target = self.lut[lab]
        if self.classes == "car":
            target = (target > 0).astype(np.uint8)
        return {"image": photometric(img, rng, self.augment), "target": target.astype(np.int64)}


class _CropView(_View):
    def __init__(self, source, out_px: int, augment=NO_AUGMENT, seed=0, crop: CropConfig = CropConfig(),
                 stream: int = 0, focus: FocusSampling = NO_FOCUS):
        self.crop, self.focus = crop, focus
        super().__init__(source, (int(out_px), int(out_px)), augment, seed, stream)

    def _usable(self) -> list[int]:
        keep = []
        for i in range(len(self.source)):
            box = self.source.record(i).get("bbox_px")
            if box and max(box[2] - box[0], box[3] - box[1]) >= self.crop.min_box_px:
                keep.append(i)
        return keep

    def _warped(self, i: int):
        """The sample cut, jittered, flipped and rotated: (sample, draw, image, labels, keypoints, visible)."""
        s, rng, n = self.source[self.positions[i]], self.rng(i), self.out_size[0]
        box = square_box(s.bbox_px, self.crop.pad_frac)
        box = self.focus.window(rng, s, box) or box
        box, flipped, angle_deg = jitter_crop(rng, self.augment, box)
        img = crop_image(s.image_rgb, box, n)
        lab = None if s.instance_labels is None else crop_image(s.instance_labels, box, n, labels=True)
        img, lab, post = flip_rotate(img, lab, n, flipped, angle_deg, self.instance_perm)
        base = crop_affine(box, n)
        M = np.hstack([post[:, :2] @ base[:, :2], (post[:, :2] @ base[:, 2] + post[:, 2])[:, None]])
        kp = s.keypoints_px @ M[:, :2].T + M[:, 2]
        visible = s.keypoints_visible
        if flipped:
            kp, visible = kp[self.keypoint_perm], visible[self.keypoint_perm]
        return s, SpatialDraw(M, flipped), photometric(img, rng, self.augment), lab, kp, visible


class Stage2View(_CropView):
    """Car crop -> semantic part classes at the crop size."""

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.category.classes

    def __getitem__(self, i: int) -> dict:
        _, _, img, lab, _, _ = self._warped(i)
        return {"image": img, "target": self.lut[lab].astype(np.int64)}


class KeypointView(_CropView):
    """Car crop -> (K, h/4, w/4) heatmaps, weights (K,), keypoints in crop pixels and visibility.

    A keypoint that is not visible (occluded, turned away, outside the crop)
    gets an all-zero heatmap with weight ``invisible_weight``: the network is
    taught a low peak there, and the peak is its confidence (sec. 5.1).
    ``box_size_px`` is max(w, h) of the car's box in crop pixels (PCK's reference).
    """

    def __init__(self, source, out_px, augment=NO_AUGMENT, seed=0, crop: CropConfig = CropConfig(),
                 sigma_cells: float = 1.0, invisible_weight: float = 1.0, stream: int = 0):
        self.sigma_cells, self.invisible_weight = sigma_cells, invisible_weight
        super().__init__(source, out_px, augment, seed, crop, stream)

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.category.keypoint_names

    def __getitem__(self, i: int) -> dict:
        s, draw, img, _, kp, visible = self._warped(i)
        n = self.out_size[0]
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(kp).all(axis=1) & (kp >= -0.5).all(axis=1) & (kp < n - 0.5).all(axis=1)
        visible = visible & inside
        heat = heatmap_targets(kp, visible, n, self.sigma_cells)
        weights = np.where(visible, 1.0, self.invisible_weight).astype(np.float32)
        x0, y0, x1, y1 = s.bbox_px
        box_side = max(x1 - x0, y1 - y0) * float(np.sqrt(abs(np.linalg.det(draw.M[:, :2]))))
        return {"image": img, "heatmaps": heat, "weights": weights, "keypoints": np.nan_to_num(kp).astype(np.float32),
                "visible": visible, "box_size_px": np.float32(box_side)}


class ConcatView:
    """Several views of one kind as one (e.g. a synthetic set and PASCAL-Part, as the paper trained)."""

    def __init__(self, views: list):
        if not views:
            raise ValueError("ConcatView: no views")
        names = [tuple(v.class_names) for v in views]
        if any(n != names[0] for n in names):
            raise ValueError(f"the sets' class or keypoint names differ: {[list(n) for n in names]}")
        self.views = list(views)
        self.offsets = np.cumsum([0] + [len(v) for v in views])

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.views[0].class_names)

    def set_epoch(self, epoch: int) -> None:
        for v in self.views:
            v.set_epoch(epoch)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(i)
        j = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return self.views[j][i - int(self.offsets[j])]
