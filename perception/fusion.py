"""Multiview fusion of per-pixel class probabilities (paper sec. 7.1.3, eq. 8-10).

The paper warps the previous frame's segmentation into the current frame (eq. 8) and
fuses it with the current one by a Bayesian update in log form (eq. 10):

    log p(j | z_1:t) = log p(z_t | j) + log p(j | z_1:t-1) - log p(z_t | z_t-1)

Depth is unknown, so, as the paper does, the warp is dense optical flow between the
two images (small motion between iterations): DIS flow (OpenCV, ``ultrafast`` preset)
on the grey image at the fusion size, from the previous frame to the current one; the
previous log-probabilities are *forward*-warped along it (each previous pixel is
splatted to where the flow moves it, :func:`forward_warp`); pixels no previous pixel
lands on (holes: disocclusions, the border) get the uniform prior, i.e. only the current frame counts there.

The prior is tempered per pixel, ``w * log p(j | z_1:t-1)`` with ``w`` in [0, 1]
(:func:`prior_weight`): ``w = prior_weight x exp(-(e / photo_sigma)^2)``, where
``prior_weight`` is a forgetting factor (old evidence decays as ``prior_weight^k``, so
consistent evidence saturates at ``1 / (1 - prior_weight)`` frames' worth instead of at
the clamp) and ``e`` is the mean absolute RGB difference between the warped previous
image and the current one at that pixel: where the warp put the wrong thing (the flow
did not follow a small part, an occlusion) the previous frame is not evidence about
this pixel and only the current frame counts. Without them (``prior_weight`` 1,
``photo_sigma`` 0: eq. 10 as printed) fusion cost 0.01 mean part IoU on held-out
30 fps sequences, because frames 33 ms apart make nearly the same errors while the
misaligned, saturated body prior eroded lights and mirrors (config/perception.yaml
has the measurements).

The last term of eq. 10 is the normaliser: a log-softmax over the classes. The result is
clamped to ``[log p_min, 0]`` so that no class is ever certain or impossible and new
evidence can overturn old. On large motion (median flow), many holes, or a scene change
(the warped previous image no longer matches the current one) the state is reset to
the current frame.

``NoFusion`` has the same interface and passes the current frame through (the
``--fusion off`` null object).
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Protocol

import cv2
import numpy as np

from .config import FusionConfig

_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


class Fusion(Protocol):
    """Turns the current frame's class log-probabilities (C, H, W) into fused ones of the same shape."""

    timings_ms: dict[str, float]

    def update(self, image_rgb: np.ndarray, log_probs: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...


class NoFusion:
    """The null fusion: every frame stands alone."""

    def __init__(self):
        self.timings_ms: dict[str, float] = {}

    def update(self, image_rgb: np.ndarray, log_probs: np.ndarray) -> np.ndarray:
        return log_probs

    def reset(self) -> None:
        pass


class LogOddsFusion:
    """Eq. 8-10 with optical-flow warping and a tempered prior; state: the previous grey and RGB images
    (fusion size) and fused log-probabilities."""

    def __init__(self, config: FusionConfig = FusionConfig()):
        self.config = config
        self._dis = cv2.DISOpticalFlow_create(_PRESETS[config.dis_preset])
        self._grey: np.ndarray | None = None
        self._rgb: np.ndarray | None = None
        self._state: np.ndarray | None = None
        self.resets = 0  # times the state restarted from a frame, after the first
        self.last_reset_reason: str | None = None
        self.timings_ms: dict[str, float] = {}

    def reset(self) -> None:
        self._grey, self._rgb, self._state = None, None, None

    def update(self, image_rgb: np.ndarray, log_probs: np.ndarray) -> np.ndarray:
        """Fuse the current ``log_probs`` (C, H, W), seen in ``image_rgb`` (any size), into the state."""
        log_probs = np.asarray(log_probs, np.float32)
        c, h, w = log_probs.shape
        t0 = time.perf_counter()
        grey = grey_at(image_rgb, (w, h))
        rgb = rgb_at(image_rgb, (w, h))
        prev, prev_grey, prev_rgb = self._state, self._grey, self._rgb
        self._grey, self._rgb = grey, rgb
        if prev is None or prev.shape != log_probs.shape:
            return self._restart(log_probs, None if prev is None else "size changed", t0)
        flow = self._dis.calc(prev_grey, grey, None)
        t1 = time.perf_counter()
        reason = self._large_motion(flow, w)
        if reason:
            return self._restart(log_probs, reason, t0)
        map_x, map_y, hole = forward_maps(flow)
        warped_grey = cv2.remap(prev_grey, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        reason = self._scene_changed(warped_grey, grey, hole)
        if reason:
            return self._restart(log_probs, reason, t0)
        prior = warp_planes(prev, map_x, map_y, hole, fill=float(-np.log(c)))  # holes: the uniform prior
        prior *= prior_weight(prev_rgb, rgb, map_x, map_y, self.config.prior_weight, self.config.photo_sigma)
        prior += log_probs
        fused = clamp_log_probs(log_softmax(prior), self.config.p_min)
        self._state = fused
        self.timings_ms = {"flow": 1e3 * (t1 - t0), "fusion": 1e3 * (time.perf_counter() - t1)}
        return fused

    def _restart(self, log_probs: np.ndarray, reason: str | None, t0: float) -> np.ndarray:
        if reason is not None:
            self.resets += 1
            self.last_reset_reason = reason
        self._state = clamp_log_probs(log_softmax(log_probs), self.config.p_min)
        self.timings_ms = {"flow": 0.0, "fusion": 1e3 * (time.perf_counter() - t0)}
        return self._state

    def _large_motion(self, flow: np.ndarray, width_px: int) -> str | None:
        sub = flow[::4, ::4]  # the median of a 1/16 sample is plenty for a threshold
        median = float(np.median(np.hypot(sub[..., 0], sub[..., 1])))
        limit = self.config.max_median_flow_frac * width_px
        return f"median flow {median:.1f} px > {limit:.1f} px" if median > limit else None

    def _scene_changed(self, warped_grey: np.ndarray, grey: np.ndarray, hole: np.ndarray) -> str | None:
        hole_frac = float(hole.mean())
        if hole_frac > self.config.max_hole_frac:
            return f"holes {hole_frac:.2f} > {self.config.max_hole_frac}"
        seen = ~hole
        diff = float(cv2.absdiff(warped_grey, grey)[seen].mean()) if seen.any() else 0.0
        if diff > self.config.scene_change_grey:
            return f"grey difference {diff:.1f} > {self.config.scene_change_grey}"
        return None


def grey_at(image_rgb: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """uint8 grey image at ``size_wh`` (area filter)."""
    grey = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY) if image_rgb.ndim == 3 else image_rgb
    if grey.shape[::-1] != tuple(size_wh):
        grey = cv2.resize(grey, tuple(size_wh), interpolation=cv2.INTER_AREA)
    return grey


def rgb_at(image_rgb: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """uint8 RGB (H, W, 3) image at ``size_wh`` (area filter); a grey image is repeated to three channels."""
    rgb = np.ascontiguousarray(image_rgb if image_rgb.ndim == 3 else np.dstack([image_rgb] * 3))
    if rgb.shape[1::-1] != tuple(size_wh):
        rgb = cv2.resize(rgb, tuple(size_wh), interpolation=cv2.INTER_AREA)
    return rgb


def prior_weight(prev_rgb: np.ndarray, rgb: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
                 forget: float, photo_sigma: float) -> np.ndarray:
    """(H, W) float32 weight of the warped previous belief: ``forget x exp(-(e / photo_sigma)^2)``.

    ``e`` is the mean absolute RGB difference (0-255) between ``prev_rgb`` read at
    (map_x, map_y) (the previous image warped like the belief) and ``rgb``: a photometric
    check of the warp, pixel by pixel. ``photo_sigma`` 0 leaves the check out (``forget``
    everywhere)."""
    h, w = rgb.shape[:2]
    if photo_sigma <= 0:
        return np.full((h, w), forget, np.float32)
    warped = cv2.remap(prev_rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    mean = np.full((1, 3), 1.0 / (3.0 * photo_sigma), np.float32)  # e / photo_sigma in one pass
    err = cv2.transform(cv2.absdiff(warped, rgb).astype(np.float32), mean).reshape(h, w)
    np.square(err, out=err)
    np.negative(err, out=err)
    return np.multiply(np.exp(err, out=err), np.float32(forget), out=err)


def forward_warp(values: np.ndarray, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward-warp (C, H, W) ``values`` along ``flow`` (H, W, 2): source pixel x moves to x + flow(x).

    Every source pixel is splatted to its nearest target pixel, carrying its displacement;
    each target takes the mean displacement of what landed on it, one-pixel gaps (rounding
    under stretching motion) are filled from their neighbours, and the values are then read
    at the source positions with bilinear interpolation. Returns the warped values (0 in
    holes) and the hole mask (H, W): targets no source pixel reaches (disocclusions, borders)."""
    map_x, map_y, hole = forward_maps(flow)
    return warp_planes(values, map_x, map_y, hole), hole


def warp_planes(values: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, hole: np.ndarray,
                fill: float = 0.0) -> np.ndarray:
    """Each (H, W) plane of ``values`` read at (map_x, map_y), bilinearly; ``fill`` in the holes."""
    warped = np.empty(values.shape, np.float32)
    for i, plane in enumerate(np.asarray(values, np.float32)):
        cv2.remap(plane, map_x, map_y, cv2.INTER_LINEAR, dst=warped[i], borderMode=cv2.BORDER_CONSTANT,
                  borderValue=fill)
    np.copyto(warped, np.float32(fill), where=hole[None])
    return warped


def forward_maps(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each target pixel, the source position (map_x, map_y; float32 for cv2.remap) found by
    splatting the forward flow, and the hole mask."""
    h, w = flow.shape[:2]
    ys, xs = _pixel_grid(h, w)
    tx = np.rint(xs + flow[..., 0]).astype(np.int64)
    ty = np.rint(ys + flow[..., 1]).astype(np.int64)
    ok = ((tx >= 0) & (tx < w) & (ty >= 0) & (ty < h)).ravel()
    target = (ty.ravel() * w + tx.ravel())[ok]
    count = np.bincount(target, minlength=h * w).astype(np.float32)
    disp = [np.bincount(target, weights=-flow[..., i].ravel()[ok], minlength=h * w).astype(np.float32)
            for i in (0, 1)]
    count, dx, dy = (a.reshape(h, w) for a in (count, *disp))
    valid = (count > 0).astype(np.float32)
    dx, dy = dx / np.maximum(count, 1), dy / np.maximum(count, 1)
    near = cv2.boxFilter(valid, -1, (3, 3), normalize=False)
    fill = (valid == 0) & (near > 0)
    for d in (dx, dy):
        mean = cv2.boxFilter(d * valid, -1, (3, 3), normalize=False) / np.maximum(near, 1e-6)
        d[fill] = mean[fill]
    hole = (valid == 0) & ~fill
    return xs + dx, ys + dy, hole


@lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    ys.flags.writeable = xs.flags.writeable = False
    return ys, xs


def log_softmax(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """log-softmax over ``axis`` (the renormalising last term of eq. 10), float32."""
    x = np.asarray(x, np.float32)
    out = x - x.max(axis=axis, keepdims=True)
    lse = np.exp(out).sum(axis=axis, keepdims=True)
    out -= np.log(lse, out=lse)
    return out


def clamp_log_probs(log_probs: np.ndarray, p_min: float) -> np.ndarray:
    """Clamp to [log p_min, 0] (paper sec. 7.1.3: fused confidence must not run away)."""
    out = np.asarray(log_probs, np.float32)
    return np.clip(out, np.float32(np.log(p_min)), np.float32(0.0), out=out)


def make_fusion(config: FusionConfig, enabled: bool | None = None) -> LogOddsFusion | NoFusion:
    """``LogOddsFusion`` when fusion is on (``enabled`` overrides the config's), else ``NoFusion``."""
    on = config.enabled if enabled is None else enabled
    return LogOddsFusion(config) if on else NoFusion()
