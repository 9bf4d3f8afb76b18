"""The CNN perception: cascade segmentation, keypoints, fusion and part instances for one frame.

docs/design.md "Perception" and the paper's sec. 5.1 and 7.1, per frame:

1. stage 1 (``car_segmenter``): the whole frame, resized to the network's input, gives the
   car probability; its mask (p > 0.5; components of at least a tenth of the largest
   one) gives the car's box, or "no car" below ``crop.min_car_px`` pixels;
2. the box, padded and squared (``models.common.square_box``), is cut from the
   full-resolution frame and resized for each crop network (sec. 7.1.1's zoom-in);
3. stage 2 (``part_segmenter``) gives part logits on the crop; the keypoint hourglass
   (``keypoints``) gives 14 heatmaps, decoded to sub-pixel peaks and confidences;
4. per-pixel class log-probabilities are assembled on the fusion grid
   (``fusion.size_px``): stage 2 inside the crop, stage 1 (background vs body) outside;
5. fusion (``flow`` + ``fusion``: eq. 8-10, or ``NoFusion``), arg-max per pixel;
6. classes split into instances by connected components and keypoints (``instances``);
   the instance image is scaled to the frame with nearest-neighbour sampling.

Keypoints are the heatmap peaks in frame pixels whatever their confidence (NaN only when
no car was found); ``keypoint_conf`` says which to trust. ``car_box_px`` is the box of
the final car mask. ``timings_ms`` holds each stage (names above) and ``total``. ``torch.set_num_threads``
is set to ``torch_threads`` of the configuration: the process is the perception worker
and owns that many cores. The networks run through the configured ``backend``
(``perception/backends.py``: torch or ONNX Runtime, the same folded networks either way); all
else (pre-processing, decoding, fusion, instances) is the same code for both.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from config.category import Category, load_category

from .backends import make_runner
from .config import PerceptionConfig
from .focus import FocusPlanner
from .fusion import log_softmax, make_fusion
from .instances import InstanceResolver, sibling_doubt
from .mask_shape import cut_thin_parts
from .metrics import side_free_name
from .models.bundle import Network, NetworkBundle, load_bundle
from .models.common import (CropBox, crop_image, crop_to_frame_px, fold_batchnorm, frame_to_crop_px, preprocess,
                            resize_frame, square_box)
from .models.hourglass import decode_heatmaps
from .types import Detections

_FLOOR_P = 1e-4  # probability given to classes stage 1 cannot tell apart, before renormalising


class CnnPerception:
    """``perception.types.Perception`` from the networks of ``weights`` (default: ``config.weights_path()``)."""

    def __init__(self, config: PerceptionConfig = PerceptionConfig(),
                 weights: NetworkBundle | str | Path | None = None,
                 category: Category | None = None, fusion: bool | None = None):
        torch.set_num_threads(config.torch_threads)
        self.config = config
        self.category = category or load_category(config.category_file)
        if not isinstance(weights, NetworkBundle):
            weights = load_bundle(config.weights_path() if weights is None else weights, config.arch)
        self.nets = weights
        self._check_names()
        self._runners = {}  # Network -> its runner (backends.Runner)
        roles = {"keypoints": weights.keypoints, "car_segmenter": weights.car, "part_segmenter": weights.parts,
                 "focus_segmenter": weights.focus}
        for role, net in ((r, n) for r, n in roles.items() if n is not None):
            fold_batchnorm(net.model.eval())
            self._runners[net] = make_runner(net, config.backend, config.torch_threads, role == "keypoints", role)
        self.fusion = make_fusion(config.fusion, fusion)
        self.resolver = InstanceResolver(self.category, config.instances)
        self.focus = FocusPlanner(self.category, config.focus)
        classes = self.category.classes
        self.body_class = classes.index("body") if "body" in classes else 1
        self.stage1_has_parts = tuple(weights.car.names) == tuple(classes)
        self.area_ratio = class_area_ratios(config.area_ratio, classes)
        names = self.category.instance_names
        unknown = [n for n in config.instances.thin_parts if n not in names]
        if unknown:
            raise ValueError(f"instances.thin_parts: {unknown} are not instances of the category "
                             f"({list(names)})")
        self.thin_part_ids = [names.index(n) for n in config.instances.thin_parts]

    def _check_names(self) -> None:
        cat, nets = self.category, self.nets
        checks = [(nets.parts, cat.classes, "class"), (nets.keypoints, cat.keypoint_names, "keypoint")]
        checks += [(nets.focus, cat.classes, "class")] if nets.focus is not None else []
        for net, want, what in checks:
            if tuple(net.names) != tuple(want):
                raise ValueError(f"{net.source}: the network's {what} names {list(net.names)} are not the "
                                 f"category's {list(want)}")
        if nets.car.names[0] != "background":
            raise ValueError(f"{nets.car.source}: stage-1 classes must start with 'background', got "
                             f"{list(nets.car.names)}")

    def process(self, image_rgb: np.ndarray, stamp_s: float, frame_index: int) -> Detections:
        if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"CnnPerception: expected an RGB uint8 (H, W, 3) frame, got {image_rgb.dtype} "
                             f"{image_rgb.shape}")
        h, w = image_rgb.shape[:2]
        grid = (min(self.config.fusion.size_px[0], w), min(self.config.fusion.size_px[1], h))
        k = len(self.category.keypoints)
        uv, conf = np.full((k, 2), np.nan), np.zeros(k)
        timer = _Timer()
        with torch.inference_mode():
            stage1 = self._run_segmenter(self.nets.car, resize_frame(image_rgb, self.nets.car.input_size))
            box = self._car_box(stage1, (w, h))
            log_probs = self._stage1_log_probs(stage1, grid)
            timer.lap("car_segmenter")
            if box is not None:
                uv, conf = self._keypoints(image_rgb, square_box(box, _pad(self.nets.keypoints, self.config), 8.0))
                timer.lap("keypoints")
                self._segment_parts(image_rgb, box, uv, conf, log_probs)
                timer.lap("part_segmenter")
        fused = self.fusion.update(image_rgb, log_probs)
        timer.add(self.fusion.timings_ms)
        uv_grid = _to_grid(uv, (w, h), grid)
        inst = self.resolver.resolve(fused.argmax(0).astype(np.uint8), uv_grid, conf, np.exp(fused.max(0)))
        cut_thin_parts(inst.labels, self.thin_part_ids, self.config.instances.thin_part_frac, self.resolver.fallback)
        labels = cv2.resize(inst.labels, (w, h), interpolation=cv2.INTER_NEAREST)
        if self.config.instances.doubt_sibling_keypoints:
            conf = sibling_doubt(self.resolver, inst.labels, uv_grid, conf)
        timer.lap("instances")
        return Detections(frame_index, stamp_s, (w, h), labels, uv, conf, car_box_px=_box_of(inst.labels, (w, h)),
                          instance_conf=inst.conf, timings_ms=timer.done(), area_ratio=self.area_ratio)

    def close(self) -> None:
        self.fusion.reset()

    # --- stages ------------------------------------------------------------------------------

    def _run_segmenter(self, net: Network, image: np.ndarray) -> torch.Tensor:
        """(C, h, w) logits (with the checkpoint's logit bias) of ``image`` at the network's input;
        (N, C, h, w) for a batch (N, H, W, 3)."""
        logits = self._runners[net](preprocess(image))
        if net.logit_bias is not None:
            logits = logits + net.logit_bias.view(1, -1, 1, 1)
        return logits if image.ndim == 4 else logits[0]

    def _segment_parts(self, image_rgb: np.ndarray, box, uv: np.ndarray, conf: np.ndarray,
                       log_probs: np.ndarray) -> None:
        """Stage 2 on the car crop and on the focus windows (perception/focus.py): in the same batch, or
        through the focus network when the weights have one (perception/models/bundle.py)."""
        frame_wh = image_rgb.shape[1], image_rgb.shape[0]
        n = self.nets.parts.input_size[0]
        part_box = square_box(box, _pad(self.nets.parts, self.config), 8.0)
        windows = self.focus.windows(uv, conf, part_box, n, frame_wh)
        focus = self.nets.focus
        if focus is None:
            crops = np.stack([crop_image(image_rgb, b, n) for b in [part_box] + [b for b, _ in windows]])
            logits = self._run_segmenter(self.nets.parts, crops)
            car_logits, window_logits = logits[0], logits[1:]
        else:
            car_logits = self._run_segmenter(self.nets.parts, crop_image(image_rgb, part_box, n))
            m = focus.input_size[0]
            window_logits = self._run_segmenter(focus, np.stack([crop_image(image_rgb, b, m) for b, _ in windows])) \
                if windows else []
        self._paste_parts(log_probs, car_logits, part_box, frame_wh)
        for (window, keypoint), wl in zip(windows, window_logits):
            self._paste_parts(log_probs, wl, window, frame_wh, fold_keypoint=keypoint)

    def _car_box(self, logits: torch.Tensor, frame_wh: tuple[int, int]):
        """The frame box (x0, y0, x1, y1) of the stage-1 car mask, or None below ``min_car_px``."""
        # argmax != 0 (a tie with background reads as background, as argmax takes the first maximum),
        # in numpy: torch's argmax over dim 0 of an NCHW tensor (ONNX Runtime's output) took 3.2 ms
        # here at 160x120, this 0.01 ms.
        planes = logits.numpy()
        car = (planes[1:].max(0) > planes[0]).astype(np.uint8)
        if int(car.sum()) < self.config.crop.min_car_px:
            return None
        n, _, stats, _ = cv2.connectedComponentsWithStats(car, connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        keep = stats[1:][areas >= 0.1 * areas.max()]
        x0, y0 = keep[:, 0].min(), keep[:, 1].min()
        x1, y1 = (keep[:, 0] + keep[:, 2]).max(), (keep[:, 1] + keep[:, 3]).max()
        sx, sy = frame_wh[0] / car.shape[1], frame_wh[1] / car.shape[0]
        return x0 * sx, y0 * sy, x1 * sx, y1 * sy

    def _stage1_log_probs(self, logits: torch.Tensor, grid: tuple[int, int]) -> np.ndarray:
        """(C, H, W) class log-probabilities on the fusion grid from stage 1 alone: its own classes when it
        was trained on the parts, else background and body (the other classes at a floor probability)."""
        probs = logits.softmax(0).numpy()
        if self.stage1_has_parts:
            planes = [cv2.resize(p, grid, interpolation=cv2.INTER_LINEAR) for p in probs]
            return np.log(np.clip(np.stack(planes), _FLOOR_P, 1.0))
        p_bg = np.clip(cv2.resize(probs[0], grid, interpolation=cv2.INTER_LINEAR), _FLOOR_P, 1 - _FLOOR_P)
        c = len(self.category.classes)
        norm = np.log1p((c - 2) * _FLOOR_P)  # background + body + (C - 2) floors, renormalised
        out = np.full((c, grid[1], grid[0]), np.log(_FLOOR_P) - norm, np.float32)
        out[0] = np.log(p_bg) - norm
        out[self.body_class] = np.log1p(-p_bg) - norm
        return out

    def _paste_parts(self, log_probs: np.ndarray, logits: torch.Tensor, box: CropBox, frame_wh,
                     fold_keypoint: int | None = None) -> None:
        """Write stage 2's log-probabilities over the grid cells whose centres fall in the crop; a focus
        window writes only the cells it gives to its keypoint's class (twin classes folded to that side)."""
        _, gh, gw = log_probs.shape
        size = logits.shape[-1]
        cols = frame_to_crop_px(np.stack([_grid_to_frame(np.arange(gw), frame_wh[0], gw), np.zeros(gw)], -1), box,
                                size)[:, 0]
        rows = frame_to_crop_px(np.stack([np.zeros(gh), _grid_to_frame(np.arange(gh), frame_wh[1], gh)], -1), box,
                                size)[:, 1]
        gx, gy = (2 * cols + 1) / size - 1, (2 * rows + 1) / size - 1
        ci, ri = np.flatnonzero(np.abs(gx) <= 1), np.flatnonzero(np.abs(gy) <= 1)
        if len(ci) == 0 or len(ri) == 0:
            return
        sample = torch.from_numpy(np.stack(np.meshgrid(gx[ci], gy[ri]), -1).astype(np.float32))[None]
        part = F.grid_sample(logits[None].float(), sample, mode="bilinear", align_corners=False)[0].numpy()
        part = log_softmax(part)
        region = log_probs[:, ri[0]:ri[-1] + 1, ci[0]:ci[-1] + 1]
        if fold_keypoint is None:
            region[:] = part
        else:  # a focus window decides only its own part (perception/focus.py)
            part, keep = self.focus.fold_twins(part, fold_keypoint, float(np.log(_FLOOR_P)))
            mine = part.argmax(0) == keep
            if self.focus.config.own_part:
                crop = region.argmax(0)
                mine |= (crop == keep) | (crop == int(self.focus.twin[keep]))
            region[:, mine] = part[:, mine]

    def _keypoints(self, image_rgb: np.ndarray, box: CropBox) -> tuple[np.ndarray, np.ndarray]:
        size = self.nets.keypoints.input_size[0]
        heatmaps = self._runners[self.nets.keypoints](preprocess(crop_image(image_rgb, box, size)))
        uv_crop, conf = decode_heatmaps(heatmaps[0])
        return crop_to_frame_px(uv_crop, box, size), conf


def class_area_ratios(ratios: dict[str, float], classes) -> dict[str, float]:
    """``area_ratio`` by class name: a part kind ("mirror") stands for its sided classes (mirror_left,
    mirror_right); a name that is neither is an error naming it."""
    out = {}
    for name, ratio in ratios.items():
        matched = [c for c in classes if c == name or side_free_name(c) == name]
        if not matched:
            raise ValueError(f"area_ratio.{name}: not a class or part kind of the category "
                             f"({', '.join(dict.fromkeys(side_free_name(c) for c in classes))})")
        out.update({c: float(ratio) for c in matched})
    return out


def _pad(net: Network, config: PerceptionConfig) -> float:
    """The crop padding a network was trained with, else the configured one."""
    return config.crop.pad_frac if net.pad_frac is None else float(net.pad_frac)


def _grid_to_frame(i: np.ndarray, frame_n: int, grid_n: int) -> np.ndarray:
    return (np.asarray(i, float) + 0.5) * frame_n / grid_n - 0.5


def _to_grid(uv: np.ndarray, frame_wh, grid_wh) -> np.ndarray:
    scale = np.array([grid_wh[0] / frame_wh[0], grid_wh[1] / frame_wh[1]])
    return (np.asarray(uv, float) + 0.5) * scale - 0.5


def _box_of(labels: np.ndarray, frame_wh) -> tuple[float, float, float, float] | None:
    """(x0, y0, x1, y1) frame pixel edges of the car's cells on the grid; None when there is none."""
    ys, xs = np.nonzero(labels > 0)
    if len(xs) == 0:
        return None
    sx, sy = frame_wh[0] / labels.shape[1], frame_wh[1] / labels.shape[0]
    return float(xs.min() * sx), float(ys.min() * sy), float((xs.max() + 1) * sx), float((ys.max() + 1) * sy)


class _Timer:
    """Per-stage wall-clock milliseconds."""

    def __init__(self):
        self.t0 = self.last = time.perf_counter()
        self.ms: dict[str, float] = {}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (now - self.last)
        self.last = now

    def add(self, timings_ms: dict[str, float]) -> None:
        self.ms.update(timings_ms)
        self.last = time.perf_counter()

    def done(self) -> dict[str, float]:
        self.ms["total"] = 1e3 * (time.perf_counter() - self.t0)
        return self.ms
