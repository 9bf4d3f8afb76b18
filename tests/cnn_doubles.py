"""Test doubles of the CNNs: networks that segment a synthetic car by its colours and find its wheels, so the
perception pipeline is tested without trained weights (tests/integration/test_cnn_perception.py, tests/unit/test_focus.py)."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from config.category import car_category
from perception.models.bundle import Network, NetworkBundle
from perception.models.common import IMAGENET_MEAN_RGB, IMAGENET_STD_RGB
from perception.models.hourglass import heatmap_targets


CAT = car_category()
W, H = 640, 480


GREY = (128, 128, 128)


CLASS_RGB = {"body": (200, 30, 30), "window": (30, 30, 200), "wheel": (30, 200, 30),
             "mirror_left": (220, 220, 40), "mirror_right": (40, 220, 220)}


WHEEL_BLUE = {"wheel_lf": 30, "wheel_rf": 60, "wheel_lb": 90, "wheel_rb": 120}  # each wheel's own blue


def synthetic_car() -> tuple[np.ndarray, np.ndarray, dict[str, tuple[float, float]]]:
    """(RGB frame, instance labels, wheel centres in frame pixels) of a colour-coded car."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = GREY
    lab = np.zeros((H, W), np.uint8)

    def paint(name, draw):
        mask = np.zeros((H, W), np.uint8)
        draw(mask)
        cls = CAT.instances[CAT.instance_id(name)].class_name
        rgb = (30, 200, WHEEL_BLUE[name]) if name in WHEEL_BLUE else CLASS_RGB[cls]
        img[mask > 0] = rgb
        lab[mask > 0] = CAT.instance_id(name)

    paint("body", lambda m: cv2.rectangle(m, (180, 190), (460, 320), 1, -1))
    paint("window", lambda m: cv2.rectangle(m, (240, 150), (400, 189), 1, -1))
    paint("mirror_l", lambda m: cv2.rectangle(m, (215, 180), (232, 192), 1, -1))
    paint("mirror_r", lambda m: cv2.rectangle(m, (408, 180), (425, 192), 1, -1))
    centres = {"wheel_lf": (215.0, 320.0), "wheel_lb": (290.0, 325.0), "wheel_rb": (355.0, 325.0),
               "wheel_rf": (425.0, 320.0)}
    for name, (u, v) in centres.items():
        paint(name, lambda m, u=u, v=v: cv2.circle(m, (int(u), int(v)), 22, 1, -1))
    return img, lab, centres


def _rgb(x: torch.Tensor) -> torch.Tensor:
    """Undo ``preprocess``: (N, 3, H, W) in 0..255."""
    mean = torch.tensor(IMAGENET_MEAN_RGB).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD_RGB).view(1, 3, 1, 1)
    return (x * std + mean) * 255.0


class ColourSegmenter(nn.Module):
    """Logits = -distance to each class's colour (the background is grey)."""

    def __init__(self, colours: list[tuple[int, int, int]]):
        super().__init__()
        self.colours = torch.tensor(colours, dtype=torch.float32)

    def forward(self, x):
        rgb = _rgb(x)
        d = ((rgb[:, None] - self.colours.view(1, -1, 3, 1, 1)) ** 2).sum(2).sqrt()
        return -d / 10.0


class WheelKeypoints(nn.Module):
    """Heatmaps with a unit Gaussian at the centroid of each wheel's colour; zeros for the other keypoints."""

    def forward(self, x):
        rgb = _rgb(x)[0]
        size = x.shape[-1]
        uv = np.zeros((len(CAT.keypoints), 2))
        vis = np.zeros(len(CAT.keypoints), bool)
        ys, xs = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
        for name, blue in WHEEL_BLUE.items():
            code = torch.tensor([30.0, 200.0, blue]).view(3, 1, 1)
            m = ((rgb - code).abs().amax(0) < 12).float()  # pure wheel colour only, not edge blends
            if m.sum() > 3:
                k = CAT.keypoint_id(name)
                uv[k] = [(xs * m).sum() / m.sum(), (ys * m).sum() / m.sum()]
                vis[k] = True
        return [torch.from_numpy(heatmap_targets(uv, vis, size))[None]]


def colour_bundle(parts_px: int = 160, kp_px: int = 128) -> NetworkBundle:
    parts = [GREY] + [CLASS_RGB.get(c, (255, 0, 255)) for c in CAT.classes[1:]]
    return NetworkBundle(Network(WheelKeypoints(), CAT.keypoint_names, (kp_px, kp_px), 0.1),
                         Network(_NotGrey(), ("background", "car"), (160, 120)),
                         Network(ColourSegmenter(parts), CAT.classes, (parts_px, parts_px), 0.1), "lite", "trained")


class _NotGrey(nn.Module):
    """Stage 1: 'car' wherever a pixel is far from the grey background."""

    def forward(self, x):
        d = (_rgb(x) - 128.0).abs().amax(1, keepdim=True)
        return torch.cat([20.0 - d, d - 20.0], 1)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))
