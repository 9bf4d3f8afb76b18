"""What the networks and their training share: input normalisation, the car crop, and the output grids.

Training (``perception/train``) and inference (``perception/cnn.py``) both go through
these functions, so a network sees at run time exactly what it saw while learning:

- :func:`preprocess`: RGB uint8 (H, W, 3) -> float32 tensor (1, 3, H, W), scaled to
  [0, 1] and normalised with the ImageNet mean/std (the statistics VGG-16 and the
  hourglass were published with).
- The car crop (docs/design.md "Perception"; paper sec. 7.1.1): a square box around the car
  mask, padded by ``pad_frac`` of its longer side, cut from the frame and resized to
  the network's square input with :func:`crop_image`. Pixel centres sit at integer
  coordinates (as in ``control/geometry.PinholeCamera``), so crop pixel ``u_c`` maps to
  frame pixel ``x0 + (u_c + 0.5) * side / size - 0.5``.
- Keypoint heatmaps are at 1/4 of the crop (``HEATMAP_STRIDE``); heatmap cell ``j``
  covers crop pixels ``[4 j, 4 j + 4)``, its centre at crop pixel ``4 j + 1.5``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import torch

IMAGENET_MEAN_RGB = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB = (0.229, 0.224, 0.225)
HEATMAP_STRIDE = 4  # keypoint heatmaps: 1/4 of the crop's resolution


def preprocess(image_rgb_uint8: np.ndarray) -> torch.Tensor:
    """RGB uint8 image(s) (H, W, 3) or (N, H, W, 3) -> float32 (N, 3, H, W), ImageNet-normalised.

    Each channel is a lookup of its 256 values in :func:`_normalised_values` (the arithmetic below done
    once per value, so the result is the arithmetic's to the bit): 0.3 ms where the arithmetic on a
    whole crop took ~0.7 ms, 3-4 times a frame."""
    img = np.asarray(image_rgb_uint8)
    if img.dtype != np.uint8 or img.ndim not in (3, 4) or img.shape[-1] != 3:
        raise ValueError(f"preprocess: expected RGB uint8 (H, W, 3) or (N, H, W, 3), got {img.dtype} {img.shape}")
    img = img if img.ndim == 4 else img[None]
    lut = _normalised_values()
    out = np.empty((img.shape[0], 3) + img.shape[1:3], np.float32)
    for c in range(3):
        np.take(lut[c], img[..., c], out=out[:, c])
    return torch.from_numpy(out)


def _normalise(x_uint8: torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32: / 255, then ImageNet mean and std (the definition)."""
    x = x_uint8.permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN_RGB).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD_RGB).view(1, 3, 1, 1)
    return (x - mean) / std


@lru_cache(maxsize=1)
def _normalised_values() -> np.ndarray:
    """(3, 256) float32: :func:`_normalise` of every uint8 value, per channel."""
    values = torch.arange(256, dtype=torch.uint8).view(1, 1, 256, 1).expand(1, 1, 256, 3).contiguous()
    lut = _normalise(values)[0, :, 0, :].numpy().copy()
    lut.flags.writeable = False
    return lut


def resize_frame(image: np.ndarray, size_wh: tuple[int, int], labels: bool = False) -> np.ndarray:
    """The whole frame at the stage-1 input size (area filter; nearest for label images)."""
    w, h = size_wh
    if image.shape[1] == w and image.shape[0] == h:
        return image
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_NEAREST if labels else cv2.INTER_AREA)


@dataclass(frozen=True)
class CropBox:
    """A square region of the frame: top-left pixel edge (x0, y0) and side, in frame pixels."""

    x0_px: float
    y0_px: float
    side_px: float

    def as_xyxy(self) -> tuple[float, float, float, float]:
        return self.x0_px, self.y0_px, self.x0_px + self.side_px, self.y0_px + self.side_px


def square_box(box_xyxy_px: tuple[float, float, float, float], pad_frac: float = 0.1,
               min_side_px: float = 8.0) -> CropBox:
    """The square crop around a car box (x0, y0, x1, y1 pixel edges): same centre, side = longer
    side * (1 + 2 ``pad_frac``). It may reach outside the frame; :func:`crop_image` pads with black."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy_px)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"square_box: empty box {box_xyxy_px}")
    side = max(max(x1 - x0, y1 - y0) * (1.0 + 2.0 * pad_frac), min_side_px)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return CropBox(cx - 0.5 * side, cy - 0.5 * side, side)


def crop_affine(box: CropBox, out_px: int) -> np.ndarray:
    """2x3 affine mapping frame pixels to crop pixels (centres at integers)."""
    s = out_px / box.side_px
    return np.array([[s, 0.0, 0.5 * s - 0.5 - s * box.x0_px],
                     [0.0, s, 0.5 * s - 0.5 - s * box.y0_px]])


def crop_image(image: np.ndarray, box: CropBox, out_px: int, labels: bool = False) -> np.ndarray:
    """The square ``box`` of ``image`` resized to ``out_px`` x ``out_px`` (black/0 outside the frame)."""
    interp = cv2.INTER_NEAREST if labels else (cv2.INTER_AREA if box.side_px > out_px else cv2.INTER_LINEAR)
    if interp == cv2.INTER_AREA:  # warpAffine has no area filter: cut, then resize
        return _crop_by_resize(image, box, out_px)
    return cv2.warpAffine(image, crop_affine(box, out_px), (out_px, out_px), flags=interp,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _crop_by_resize(image: np.ndarray, box: CropBox, out_px: int) -> np.ndarray:
    h, w = image.shape[:2]
    x0, y0 = int(round(box.x0_px)), int(round(box.y0_px))
    side = max(int(round(box.side_px)), 1)
    canvas = np.zeros((side, side) + image.shape[2:], image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if sx1 > sx0 and sy1 > sy0:
        canvas[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return cv2.resize(canvas, (out_px, out_px), interpolation=cv2.INTER_AREA)


def crop_to_frame_px(uv_crop_px: np.ndarray, box: CropBox, out_px: int) -> np.ndarray:
    """(N, 2) crop pixels -> frame pixels (inverse of :func:`frame_to_crop_px`)."""
    s = box.side_px / out_px
    uv = np.asarray(uv_crop_px, float)
    return np.stack([box.x0_px + (uv[..., 0] + 0.5) * s - 0.5, box.y0_px + (uv[..., 1] + 0.5) * s - 0.5], -1)


def frame_to_crop_px(uv_frame_px: np.ndarray, box: CropBox, out_px: int) -> np.ndarray:
    """(N, 2) frame pixels -> crop pixels."""
    s = out_px / box.side_px
    uv = np.asarray(uv_frame_px, float)
    return np.stack([(uv[..., 0] - box.x0_px + 0.5) * s - 0.5, (uv[..., 1] - box.y0_px + 0.5) * s - 0.5], -1)


def heatmap_to_crop_px(uv_heatmap: np.ndarray) -> np.ndarray:
    """Heatmap cell coordinates (centres at integers) -> crop pixels."""
    return (np.asarray(uv_heatmap, float) + 0.5) * HEATMAP_STRIDE - 0.5


def crop_to_heatmap_px(uv_crop_px: np.ndarray) -> np.ndarray:
    """Crop pixels -> heatmap cell coordinates (where a training target's Gaussian is centred)."""
    return (np.asarray(uv_crop_px, float) + 0.5) / HEATMAP_STRIDE - 0.5


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def fold_batchnorm(model: torch.nn.Module) -> torch.nn.Module:
    """Fold every BatchNorm2d that directly follows a Conv2d in a Sequential into that conv (inference
    only: eval-mode statistics), replacing the BN by Identity. Returns ``model``, changed in place."""
    for seq in [m for m in model.modules() if isinstance(m, torch.nn.Sequential)]:
        for i in range(len(seq) - 1):
            conv, bn = seq[i], seq[i + 1]
            if isinstance(conv, torch.nn.Conv2d) and isinstance(bn, torch.nn.BatchNorm2d) and bn.track_running_stats:
                seq[i] = torch.nn.utils.fusion.fuse_conv_bn_eval(conv.eval(), bn.eval())
                seq[i + 1] = torch.nn.Identity()
    return model
