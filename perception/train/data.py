"""Training data for one run: open the set, hold out cars, build the view, weigh the classes.

``--data DIR`` may be a synthetic set (``dataset.json``, docs/dataset-format.md),
a PASCAL-Part root (``Annotations_Part/``) or a PASCAL3D+ root
(``Annotations/car_pascal/``); the kind is told by what the folder holds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from perception.datasets.augment import NO_AUGMENT, AugmentConfig
from perception.datasets.synthetic import SyntheticSet, split_by_car
from perception.datasets.views import ConcatView, CropConfig, FocusSampling, KeypointView, Stage1View, Stage2View
from perception.models.common import preprocess
from perception.models.factory import default_input_size

from .config import TrainConfig

WEIGHT_CLIP = (0.1, 10.0)  # class weights are clipped to this range
FREQUENCY_SAMPLES = 200  # label images scanned for the class frequencies


def open_set(folder: Path):
    """The labelled set in ``folder``: synthetic, PASCAL-Part or PASCAL3D+ (by its layout)."""
    folder = Path(folder)
    if (folder / "dataset.json").is_file():
        return SyntheticSet(folder)
    if (folder / "Annotations_Part").is_dir():
        from perception.datasets.pascal import PascalPartSet

        return PascalPartSet(folder)
    if (folder / "Annotations" / "car_pascal").is_dir():
        from perception.datasets.pascal import Pascal3DSet

        return Pascal3DSet(folder)
    raise ValueError(f"--data {folder}: not a dataset (no dataset.json, Annotations_Part/ or "
                     "Annotations/car_pascal/); make one with `mavinspect dataset synth --out DIR`")


def input_size(cfg: TrainConfig) -> tuple[int, int]:
    return cfg.input_size or default_input_size(cfg.kind, cfg.arch, cfg.stage)


def make_view(cfg: TrainConfig, source, augment: bool, stream: int = 0):
    """The training view of ``source`` this run trains on (stage 1, stage 2 or keypoints)."""
    aug = AugmentConfig() if (augment and cfg.augment) else NO_AUGMENT
    w, h = input_size(cfg)
    crop = CropConfig(pad_frac=cfg.pad_frac)
    if cfg.kind == "keypoints":
        return KeypointView(source, w, aug, cfg.seed, crop, sigma_cells=cfg.sigma_cells, stream=stream)
    if cfg.stage == 1:
        return Stage1View(source, (w, h), aug, cfg.seed, classes=cfg.stage1_classes, stream=stream)
    return Stage2View(source, w, aug, cfg.seed, crop, stream=stream, focus=focus_sampling(cfg, source.category))


def focus_sampling(cfg: TrainConfig, category) -> FocusSampling:
    """The run's focus-window sampling (``--focus-*``); an unknown keypoint name is an error listing the known."""
    names = category.keypoint_names
    unknown = [k for k in cfg.focus_keypoints if k not in names]
    if cfg.focus_fraction and unknown:
        raise ValueError(f"--focus-keypoints: unknown keypoint(s) {unknown} (the category's: {list(names)})")
    ids = tuple(names.index(k) for k in cfg.focus_keypoints if k in names)
    return FocusSampling(cfg.focus_fraction, ids, cfg.focus_side_frac, centre_jitter_frac=cfg.focus_jitter)


def _open_checked(cfg: TrainConfig, folder: Path):
    source = open_set(folder)
    if cfg.kind == "segmentation" and not source.has_masks:
        raise ValueError(f"--data {folder}: this set has no part masks; it can train keypoints only")
    if cfg.kind == "keypoints" and not source.has_keypoints:
        raise ValueError(f"--data {folder}: this set has no keypoints (PASCAL-Part); "
                         "use PASCAL3D+ or a synthetic set")
    return source


def split_views(cfg: TrainConfig):
    """(train view, held-out view or None, split description) for ``cfg``; each set is split by car."""
    trains, vals, held = [], [], []
    for stream, folder in enumerate(cfg.data):
        source = _open_checked(cfg, folder)
        cars = source.car_names()
        train_idx, val_idx = split_by_car(cars, cfg.val_fraction, cfg.seed)
        trains.append(make_view(cfg, source.subset(train_idx), augment=True, stream=stream))
        if val_idx:
            vals.append(make_view(cfg, source.subset(val_idx), augment=False, stream=stream))
        prefix = f"{folder.name}/" if len(cfg.data) > 1 else ""
        held += sorted({prefix + cars[i] for i in val_idx})
    train = trains[0] if len(trains) == 1 else ConcatView(trains)
    val = None if not vals else vals[0] if len(vals) == 1 else ConcatView(vals)
    if len(train) == 0:
        raise ValueError(f"--data {' '.join(map(str, cfg.data))}: no usable training samples (every car box "
                         f"under {CropConfig().min_box_px} px, or no car in view)")
    split = {"train_samples": len(train), "val_samples": len(val) if val else 0, "val_cars": held}
    return train, (val if val is not None and len(val) else None), split


def class_frequencies(view, num_classes: int, limit: int = FREQUENCY_SAMPLES) -> np.ndarray:
    """Pixel frequency of each class over up to ``limit`` samples of the view (evenly spaced)."""
    counts = np.zeros(num_classes, np.float64)
    for i in np.unique(np.linspace(0, len(view) - 1, min(limit, len(view))).astype(int)):
        counts += np.bincount(view[int(i)]["target"].ravel(), minlength=num_classes)[:num_classes]
    return counts / max(counts.sum(), 1.0)


def class_weights(freq: np.ndarray, method: str) -> np.ndarray:
    """Loss weight per class: ``none`` (ones), ``inverse_sqrt`` (1/sqrt f), ``median_frequency``
    (median f / f, Eigen & Fergus 2015), normalised to a pixel-weighted mean of 1 and clipped.

    A class absent from the sample gets weight 1. Heavy weights make a net
    over-predict small parts; adding ``logit_bias = -log(weight)`` to its logits at
    inference undoes the prior shift (notes/machine.md measured lights 0.46 -> ~0.6 IoU).
    """
    freq = np.asarray(freq, np.float64)
    present = freq > 0
    w = np.ones_like(freq)
    if method == "inverse_sqrt":
        w[present] = 1.0 / np.sqrt(freq[present])
    elif method == "median_frequency":
        w[present] = np.median(freq[present]) / freq[present]
    elif method != "none":
        raise ValueError(f"--class-weighting: unknown method {method!r}")
    if method != "none":
        w[present] /= float((w[present] * freq[present]).sum() / freq[present].sum())
    return np.clip(w, *WEIGHT_CLIP)


def collate(items: list[dict]) -> dict:
    """Stack a list of view items; the uint8 images become the networks' normalised input."""
    batch = {"image": preprocess(np.stack([it["image"] for it in items]))}
    for key in items[0]:
        if key != "image":
            batch[key] = torch.from_numpy(np.stack([np.asarray(it[key]) for it in items]))
    return batch
