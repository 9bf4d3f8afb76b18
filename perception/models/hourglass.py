"""Stacked hourglass network for car keypoints (paper sec. 5.1; Newell, Yang & Deng 2016).

Architecture as in Newell et al.: a stem (7x7/2 conv, residual, max-pool, two residuals)
brings the crop to 1/4 resolution; each hourglass is recursive (pool -> residual ->
inner hourglass -> residual -> nearest upsample, plus a residual skip at every scale);
after each hourglass a residual and a 1x1 conv give features and one heatmap per
keypoint; between stacks the features and the heatmaps are mapped back by 1x1 convs
and added to the stack's input (intermediate supervision). Residual modules are the
pre-activation bottlenecks (BN-ReLU-1x1, BN-ReLU-3x3, BN-ReLU-1x1) of the paper.

Training contract (what :func:`decode_heatmaps` expects): the network's forward returns
a list of ``stacks`` tensors (N, K, H/4, W/4), one per stack; every one is supervised
by MSE against :func:`heatmap_targets` (a Gaussian of peak 1, sigma 1 heatmap cell, at
each visible keypoint; all zeros for a keypoint that is not visible), so the value of
the peak is the keypoint's confidence (the paper's "confidence scores", sec. 5.1).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .common import crop_to_heatmap_px, heatmap_to_crop_px


class Residual(nn.Module):
    """Newell's bottleneck residual module (pre-activation), with a 1x1 skip when channels change."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        mid = max(c_out // 2, 1)
        self.body = nn.Sequential(
            nn.BatchNorm2d(c_in), nn.ReLU(inplace=True), nn.Conv2d(c_in, mid, 1),
            nn.BatchNorm2d(mid), nn.ReLU(inplace=True), nn.Conv2d(mid, mid, 3, padding=1),
            nn.BatchNorm2d(mid), nn.ReLU(inplace=True), nn.Conv2d(mid, c_out, 1))
        self.skip = nn.Identity() if c_in == c_out else nn.Conv2d(c_in, c_out, 1)

    def forward(self, x):
        return self.body(x) + self.skip(x)


class Hourglass(nn.Module):
    """One hourglass of ``depth`` scales (Newell et al., fig. 3): skip branch + pooled branch."""

    def __init__(self, depth: int, channels: int):
        super().__init__()
        self.up1 = Residual(channels, channels)
        self.low1 = nn.Sequential(nn.MaxPool2d(2), Residual(channels, channels))
        self.low2 = Hourglass(depth - 1, channels) if depth > 1 else Residual(channels, channels)
        self.low3 = Residual(channels, channels)

    def forward(self, x):
        low = self.low3(self.low2(self.low1(x)))
        low = nn.functional.interpolate(low, size=x.shape[-2:], mode="nearest")
        return self.up1(x) + low


class StackedHourglass(nn.Module):
    """``stacks`` hourglasses of ``channels`` features; forward -> list of (N, K, H/4, W/4) heatmaps."""

    def __init__(self, num_keypoints: int, stacks: int = 8, channels: int = 256, depth: int = 4,
                 stem_channels: int = 64):
        super().__init__()
        if num_keypoints < 1 or stacks < 1 or depth < 1:
            raise ValueError(f"StackedHourglass: num_keypoints {num_keypoints}, stacks {stacks}, depth {depth} "
                             "must be >= 1")
        mid = max(channels // 2, stem_channels)
        self.stem = nn.Sequential(
            nn.Conv2d(3, stem_channels, 7, stride=2, padding=3), nn.BatchNorm2d(stem_channels), nn.ReLU(inplace=True),
            Residual(stem_channels, mid), nn.MaxPool2d(2), Residual(mid, mid), Residual(mid, channels))
        self.hourglasses = nn.ModuleList(Hourglass(depth, channels) for _ in range(stacks))
        self.features = nn.ModuleList(
            nn.Sequential(Residual(channels, channels), nn.Conv2d(channels, channels, 1),
                          nn.BatchNorm2d(channels), nn.ReLU(inplace=True)) for _ in range(stacks))
        self.heads = nn.ModuleList(nn.Conv2d(channels, num_keypoints, 1) for _ in range(stacks))
        self.merge_features = nn.ModuleList(nn.Conv2d(channels, channels, 1) for _ in range(stacks - 1))
        self.merge_heatmaps = nn.ModuleList(nn.Conv2d(num_keypoints, channels, 1) for _ in range(stacks - 1))
        self.num_keypoints = num_keypoints

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        outputs = []
        for i, hourglass in enumerate(self.hourglasses):
            feat = self.features[i](hourglass(x))
            heat = self.heads[i](feat)
            outputs.append(heat)
            if i < len(self.hourglasses) - 1:
                x = x + self.merge_features[i](feat) + self.merge_heatmaps[i](heat)
        return outputs


def heatmap_targets(uv_crop_px: np.ndarray, visible: np.ndarray, crop_px: int, sigma_cells: float = 1.0) -> np.ndarray:
    """(K, crop/4, crop/4) float32 training targets: a unit-peak Gaussian per visible keypoint, else zeros."""
    size = crop_px // 4
    uv = crop_to_heatmap_px(np.asarray(uv_crop_px, float).reshape(-1, 2))
    vis = np.asarray(visible, bool).ravel() & np.isfinite(uv).all(axis=1)
    grid = np.arange(size, dtype=np.float32)
    out = np.zeros((len(uv), size, size), np.float32)
    for k in np.flatnonzero(vis):
        gx = np.exp(-0.5 * ((grid - uv[k, 0]) / sigma_cells) ** 2)
        gy = np.exp(-0.5 * ((grid - uv[k, 1]) / sigma_cells) ** 2)
        out[k] = gy[:, None] * gx[None, :]
    return out


def decode_heatmaps(heatmaps: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """(K, h, w) heatmaps -> ((K, 2) crop pixels, (K,) confidence in [0, 1]).

    The peak is refined to sub-cell precision by a parabola through it and its two
    neighbours on each axis (the offset clipped to half a cell); confidence is the
    peak value clipped to [0, 1] (the targets' peak is 1, see the module docstring)."""
    h = heatmaps.detach().float().cpu().numpy() if isinstance(heatmaps, torch.Tensor) else np.asarray(heatmaps, float)
    k, rows, cols = h.shape
    flat = h.reshape(k, -1)
    idx = flat.argmax(axis=1)
    y, x = np.divmod(idx, cols)
    peak = flat[np.arange(k), idx]
    dx = _parabola_offset(h, x, y, axis=1)
    dy = _parabola_offset(h, x, y, axis=0)
    uv_cells = np.stack([x + dx, y + dy], axis=1)
    return heatmap_to_crop_px(uv_cells), np.clip(peak, 0.0, 1.0)


def _parabola_offset(h: np.ndarray, x: np.ndarray, y: np.ndarray, axis: int) -> np.ndarray:
    k, rows, cols = h.shape
    n = cols if axis == 1 else rows
    c = x if axis == 1 else y
    lo, hi = np.clip(c - 1, 0, n - 1), np.clip(c + 1, 0, n - 1)
    ks = np.arange(k)
    centre = h[ks, y, x]
    left = h[ks, y, lo] if axis == 1 else h[ks, lo, x]
    right = h[ks, y, hi] if axis == 1 else h[ks, hi, x]
    curv = left - 2.0 * centre + right
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(curv < 0, 0.5 * (left - right) / curv, 0.0)
    off = np.where((c > 0) & (c < n - 1), off, 0.0)
    return np.clip(off, -0.5, 0.5)
