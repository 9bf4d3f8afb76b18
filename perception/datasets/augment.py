"""Training-time augmentation: spatial (flip, scale, rotation, crop jitter) and photometric.

Spatial changes are 2x3 affine maps applied alike to the image (bilinear, with
an area pre-filter when shrinking, as inference resizes), the instance labels
(nearest) and the keypoints, so the three stay consistent. Car crops are cut
from a jittered box exactly as inference cuts them, then flipped and rotated
(:func:`jitter_crop`, :func:`flip_rotate`); full frames take one affine map
(:func:`draw_spatial`). A horizontal flip also swaps left and right: the instance ids
(``wheel_lf`` <-> ``wheel_rf``) and the keypoint order, from the category's
names (:func:`mirror_name`), so it works for any category file. Photometric
changes (Oliveira et al. 2018's colour augmentation, the paper's sec. 7.1.2):
brightness, contrast, saturation, hue, Gaussian blur, pixel noise, JPEG
re-encoding. Every draw comes from the ``np.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from perception.models.common import CropBox

# Token swaps that mirror a name left <-> right ("wheel_lf" -> "wheel_rf", "mirror_left" -> "mirror_right").
_MIRROR_TOKENS = {"l": "r", "r": "l", "left": "right", "right": "left", "lf": "rf", "rf": "lf",
                  "lb": "rb", "rb": "lb", "ul": "ur", "ur": "ul", "ll": "lr", "lr": "ll"}


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the random changes; zero everywhere (``NO_AUGMENT``) is the identity."""

    flip_p: float = 0.5
    scale_range: tuple[float, float] = (0.85, 1.15)  # zoom about the output centre
    rotation_deg: float = 10.0  # uniform in [-r, r]
    shift_frac: float = 0.08  # translation, fraction of the output size (crop jitter)
    brightness: float = 0.25  # multiply by 1 + U(-b, b)
    contrast: float = 0.25  # blend with the mean grey by 1 + U(-c, c)
    saturation: float = 0.3
    hue_deg: float = 8.0
    blur_p: float = 0.2
    blur_sigma_px: tuple[float, float] = (0.4, 1.4)
    noise_p: float = 0.3
    noise_sigma: tuple[float, float] = (2.0, 8.0)  # in 0..255 grey levels
    jpeg_p: float = 0.3
    jpeg_quality: tuple[int, int] = (35, 90)


NO_AUGMENT = AugmentConfig(flip_p=0.0, scale_range=(1.0, 1.0), rotation_deg=0.0, shift_frac=0.0,
                           brightness=0.0, contrast=0.0, saturation=0.0, hue_deg=0.0, blur_p=0.0,
                           noise_p=0.0, jpeg_p=0.0)


def mirror_name(name: str) -> str:
    """The name of the left/right counterpart (``"headlight_l"`` -> ``"headlight_r"``); itself if none."""
    return "_".join(_MIRROR_TOKENS.get(t, t) for t in name.split("_"))


def mirror_permutation(names: tuple[str, ...] | list[str]) -> np.ndarray:
    """``perm[i]`` = position of the mirror of ``names[i]`` (``i`` when it has none in ``names``)."""
    names = list(names)
    return np.array([names.index(m) if (m := mirror_name(n)) in names else i for i, n in enumerate(names)], int)


@dataclass(frozen=True)
class SpatialDraw:
    """One sample's spatial change: the 2x3 map from source pixels to output pixels, and the flip."""

    M: np.ndarray  # (2, 3) float64, source -> output pixel coordinates (pixel centres at integers)
    flipped: bool


def box_to_output(box: tuple[float, float, float, float], out_size: tuple[int, int]) -> np.ndarray:
    """The 2x3 map taking the box ``(x0, y0, x1, y1)`` (x1, y1 exclusive) onto an output of ``(w, h)``."""
    x0, y0, x1, y1 = box
    w, h = out_size
    sx, sy = w / (x1 - x0), h / (y1 - y0)
    # pixel edges map to edges: x_out + 0.5 = sx * (x_src + 0.5 - x0)
    return np.array([[sx, 0.0, sx * (0.5 - x0) - 0.5], [0.0, sy, sy * (0.5 - y0) - 0.5]])


def draw_spatial(rng: np.random.Generator, cfg: AugmentConfig, base: np.ndarray,
                 out_size: tuple[int, int]) -> SpatialDraw:
    """Compose ``base`` (source -> output) with a random flip, zoom, rotation and shift about the centre."""
    w, h = out_size
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    flipped = bool(rng.random() < cfg.flip_p)
    scale = float(rng.uniform(*cfg.scale_range))
    angle = math.radians(float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)))
    shift = rng.uniform(-cfg.shift_frac, cfg.shift_frac, size=2) * np.array([w, h])
    ca, sa = math.cos(angle) * scale, math.sin(angle) * scale
    A = np.array([[ca, -sa], [sa, ca]])
    if flipped:
        A = A @ np.diag([-1.0, 1.0])
    B = base[:, :2]
    M = np.empty((2, 3))
    M[:, :2] = A @ B
    M[:, 2] = A @ (base[:, 2] - c) + c + shift
    return SpatialDraw(M=M, flipped=flipped)


def jitter_crop(rng: np.random.Generator, cfg: AugmentConfig, box: CropBox) -> tuple[CropBox, bool, float]:
    """A randomly zoomed and shifted copy of the square crop ``box``, a flip and a rotation (degrees).

    The crop itself is then cut exactly as inference cuts it (``crop_image``), so an
    unrotated sample is what the network sees at run time, only from a moved box.
    """
    flipped = bool(rng.random() < cfg.flip_p)
    scale = float(rng.uniform(*cfg.scale_range))
    angle_deg = float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg))
    shift = rng.uniform(-cfg.shift_frac, cfg.shift_frac, size=2)
    side = box.side_px / scale
    cx, cy = box.x0_px + box.side_px / 2 + shift[0] * side, box.y0_px + box.side_px / 2 + shift[1] * side
    return CropBox(cx - side / 2, cy - side / 2, side), flipped, angle_deg


def flip_rotate(image: np.ndarray, labels: np.ndarray | None, out_px: int, flipped: bool, angle_deg: float,
                instance_perm: np.ndarray | None):
    """Mirror (exactly) and rotate a square crop about its centre; returns (image, labels, 2x3 map)."""
    M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if flipped:
        image = np.ascontiguousarray(image[:, ::-1])
        M = np.array([[-1.0, 0.0, out_px - 1.0], [0.0, 1.0, 0.0]])
        if labels is not None:
            labels = np.ascontiguousarray(labels[:, ::-1])
            labels = labels if instance_perm is None else instance_perm.astype(labels.dtype)[labels]
    if angle_deg:
        c = (out_px - 1) / 2.0
        R = cv2.getRotationMatrix2D((c, c), angle_deg, 1.0)
        image = cv2.warpAffine(image, R, (out_px, out_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if labels is not None:
            labels = cv2.warpAffine(labels, R, (out_px, out_px), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT)
        M = np.hstack([R[:, :2] @ M[:, :2], (R[:, :2] @ M[:, 2] + R[:, 2])[:, None]])
    return image, labels, M


def warp_sample(image_rgb: np.ndarray, labels: np.ndarray | None, keypoints_px: np.ndarray | None,
                draw: SpatialDraw, out_size: tuple[int, int], instance_perm: np.ndarray | None = None,
                keypoint_perm: np.ndarray | None = None):
    """Apply ``draw`` to an image, its instance labels and keypoints; swap left/right when flipped.

    Returns ``(image, labels, keypoints)``; pixels from outside the source are
    black in the image and background (0) in the labels.
    """
    w, h = out_size
    img = cv2.warpAffine(*_area_prescaled(image_rgb, draw.M), (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)
    lab = None
    if labels is not None:
        lab = cv2.warpAffine(labels, draw.M, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        if draw.flipped and instance_perm is not None:
            lab = instance_perm.astype(lab.dtype)[lab]
    kp = None
    if keypoints_px is not None:
        kp = keypoints_px @ draw.M[:, :2].T + draw.M[:, 2]
        if draw.flipped and keypoint_perm is not None:
            kp = kp[keypoint_perm]
    return img, lab, kp


def _area_prescaled(image: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """When ``M`` shrinks the image, shrink it first with the area filter (as inference's
    ``crop_image``/``resize_frame`` do) and return the map from the smaller image."""
    scale = float(np.sqrt(abs(np.linalg.det(M[:, :2]))))
    h, w = image.shape[:2]
    if scale >= 0.8:
        return image, M
    sw, sh = max(1, round(w * scale)), max(1, round(h * scale))
    small = cv2.resize(image, (sw, sh), interpolation=cv2.INTER_AREA)
    fx, fy = sw / w, sh / h  # small pixel = (x + 0.5) * f - 0.5; invert it and compose
    R_inv = np.array([[1 / fx, 0.0, 0.5 / fx - 0.5], [0.0, 1 / fy, 0.5 / fy - 0.5]])
    M2 = np.empty((2, 3))
    M2[:, :2] = M[:, :2] @ R_inv[:, :2]
    M2[:, 2] = M[:, :2] @ R_inv[:, 2] + M[:, 2]
    return small, M2


def photometric(image_rgb: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Colour jitter, then blur, noise and JPEG re-encoding, each with its probability."""
    img = image_rgb.astype(np.float32)
    img = _colour(img, rng, cfg)
    if rng.random() < cfg.blur_p:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(*cfg.blur_sigma_px)))
    if rng.random() < cfg.noise_p:
        img = img + rng.normal(0.0, float(rng.uniform(*cfg.noise_sigma)), img.shape).astype(np.float32)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if rng.random() < cfg.jpeg_p:
        quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return out


def _colour(img: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    if cfg.brightness:
        img = img * (1.0 + float(rng.uniform(-cfg.brightness, cfg.brightness)))
    if cfg.contrast:
        mean = float(img.mean())
        img = (img - mean) * (1.0 + float(rng.uniform(-cfg.contrast, cfg.contrast))) + mean
    if cfg.saturation or cfg.hue_deg:
        hsv = cv2.cvtColor(np.clip(img, 0, 255) / 255.0, cv2.COLOR_RGB2HSV)  # H in degrees for float input
        hsv[..., 0] = (hsv[..., 0] + float(rng.uniform(-cfg.hue_deg, cfg.hue_deg))) % 360.0
        hsv[..., 1] = np.clip(hsv[..., 1] * (1.0 + float(rng.uniform(-cfg.saturation, cfg.saturation))), 0, 1)
        img = cv2.cvtColor(hsv.astype(np.float32), cv2.COLOR_HSV2RGB) * 255.0
    return img
