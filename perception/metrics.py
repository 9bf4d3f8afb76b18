"""Perception metrics (sec. 7.1.6 and 8.1): PCK@alpha, per-class IoU, mean IoU, pixel accuracy.

Segmentation metrics come from the confusion matrix ``n[i, j]`` = pixels of
ground-truth class ``i`` predicted as ``j``, with ``t_i = sum_j n[i, j]``:

- pixel accuracy ``PA = sum_i n_ii / sum_i t_i`` (background included);
- ``IoU_i = n_ii / (t_i + sum_j n_ji - n_ii)``;
- mean IoU: the mean of ``IoU_i`` over the classes that occur (in the ground
  truth or the prediction), by default without the background (the parts'
  mean the targets speak of); a class that never occurs has no IoU (None).

PCK@alpha (Tulsiani & Malik 2015): a visible ground-truth keypoint is correct
when the prediction lies within ``alpha * max(box width, box height)`` pixels;
PCK is the fraction correct over all visible keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def confusion_matrix(truth: np.ndarray, pred: np.ndarray, num_classes: int,
                     ignore_index: int | None = None) -> np.ndarray:
    """(C, C) int64 counts ``n[i, j]`` of pixels of class ``i`` predicted ``j``."""
    truth, pred = np.asarray(truth).ravel().astype(np.int64), np.asarray(pred).ravel().astype(np.int64)
    if truth.shape != pred.shape:
        raise ValueError(f"truth and prediction differ in size: {truth.size} vs {pred.size}")
    keep = np.ones(truth.shape, bool) if ignore_index is None else truth != ignore_index
    truth, pred = truth[keep], pred[keep]
    for name, a in (("truth", truth), ("prediction", pred)):
        if a.size and (a.min() < 0 or a.max() >= num_classes):
            raise ValueError(f"{name} has class ids outside 0..{num_classes - 1}: {a.min()}..{a.max()}")
    return np.bincount(truth * num_classes + pred, minlength=num_classes ** 2).reshape(num_classes, num_classes)


def per_class_iou(conf: np.ndarray) -> list[float | None]:
    """``IoU_i = n_ii / (t_i + sum_j n_ji - n_ii)``; None for a class absent from truth and prediction."""
    conf = np.asarray(conf, dtype=np.float64)
    tp = np.diag(conf)
    union = conf.sum(axis=1) + conf.sum(axis=0) - tp
    return [float(tp[i] / union[i]) if union[i] > 0 else None for i in range(len(tp))]


def matched_area_ratios(truth: np.ndarray, pred: np.ndarray, n_labels: int, min_area_frac: float = 0.002,
                        min_iou: float = 0.3) -> dict[int, float]:
    """``{label: predicted / labelled pixels}`` of each label covering at least ``min_area_frac`` of the
    image whose prediction overlaps it with IoU >= ``min_iou``: how big a found part's mask is (below 1:
    under-segmented). A part not found is not a ratio (the servo then sees no mask at all)."""
    out = {}
    counts = np.bincount(truth.ravel(), minlength=n_labels)
    for k in np.flatnonzero(counts[1:] >= min_area_frac * truth.size) + 1:
        g, q = truth == k, pred == k
        inter = int((g & q).sum())
        if inter and inter / int((g | q).sum()) >= min_iou:
            out[int(k)] = float(q.sum() / counts[k])
    return out


def mean_iou(conf: np.ndarray, include_background: bool = False) -> float | None:
    """Mean of the defined per-class IoUs (class 0 left out unless ``include_background``)."""
    ious = per_class_iou(conf)[0 if include_background else 1:]
    vals = [v for v in ious if v is not None]
    return float(np.mean(vals)) if vals else None


def pixel_accuracy(conf: np.ndarray) -> float | None:
    """``PA = sum_i n_ii / sum_i t_i``; None when there are no pixels."""
    conf = np.asarray(conf, dtype=np.float64)
    total = conf.sum()
    return float(np.trace(conf) / total) if total > 0 else None


def pck_counts(pred_px: np.ndarray, truth_px: np.ndarray, visible: np.ndarray, box_size_px,
               alpha: float = 0.1) -> tuple[int, int]:
    """(correct, visible) keypoints; ``box_size_px`` = max(w, h) of each image's box.

    Arrays are (K, 2) for one image or (N, K, 2) for N images (``box_size_px`` scalar or (N,)).
    """
    pred, truth = np.asarray(pred_px, float), np.asarray(truth_px, float)
    visible = np.asarray(visible, bool)
    if pred.ndim == 2:
        pred, truth, visible = pred[None], truth[None], visible[None]
    size = np.broadcast_to(np.asarray(box_size_px, float).reshape(-1, 1), visible.shape)
    if pred.shape != truth.shape or visible.shape != pred.shape[:2]:
        raise ValueError(f"PCK: shapes differ: pred {pred.shape}, truth {truth.shape}, visible {visible.shape}")
    dist = np.linalg.norm(np.nan_to_num(pred - truth, nan=np.inf), axis=-1)
    correct = (dist <= alpha * size) & visible
    return int(correct.sum()), int(visible.sum())


def pck(pred_px, truth_px, visible, box_size_px, alpha: float = 0.1) -> float | None:
    """PCK@alpha over all visible keypoints; None when none is visible."""
    correct, total = pck_counts(pred_px, truth_px, visible, box_size_px, alpha)
    return correct / total if total else None


@dataclass
class SegmentationScore:
    """Accumulates a confusion matrix over images; reports the metrics of sec. 7.1.6."""

    class_names: tuple[str, ...]

    def __post_init__(self):
        self.conf = np.zeros((len(self.class_names),) * 2, np.int64)

    def add(self, truth: np.ndarray, pred: np.ndarray) -> None:
        self.conf += confusion_matrix(truth, pred, len(self.class_names))

    def summary(self) -> dict:
        return {"mean_iou": mean_iou(self.conf), "pixel_accuracy": pixel_accuracy(self.conf),
                "per_class_iou": dict(zip(self.class_names, per_class_iou(self.conf)))}


@dataclass
class KeypointScore:
    """Accumulates PCK@alpha counts over images, overall and per keypoint."""

    names: tuple[str, ...]
    alpha: float = 0.1

    def __post_init__(self):
        self.correct = np.zeros(len(self.names), np.int64)
        self.total = np.zeros(len(self.names), np.int64)

    def add(self, pred_px, truth_px, visible, box_size_px) -> None:
        pred, truth, vis = np.asarray(pred_px, float), np.asarray(truth_px, float), np.asarray(visible, bool)
        if pred.ndim == 2:
            pred, truth, vis = pred[None], truth[None], vis[None]
        for k in range(len(self.names)):
            c, t = pck_counts(pred[:, k:k + 1], truth[:, k:k + 1], vis[:, k:k + 1], box_size_px, self.alpha)
            self.correct[k] += c
            self.total[k] += t

    def summary(self) -> dict:
        total = int(self.total.sum())
        return {"pck": float(self.correct.sum() / total) if total else None, "alpha": self.alpha,
                "visible_keypoints": total,
                "per_keypoint_pck": {n: (float(c / t) if t else None)
                                     for n, c, t in zip(self.names, self.correct, self.total)}}


SIDE_SUFFIXES = ("_left", "_right")


def side_free_name(name: str) -> str:
    """``mirror_left`` -> ``mirror``: the part kind, whichever side of the car it is on."""
    for suffix in SIDE_SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def merge_classes(conf: np.ndarray, names: tuple[str, ...], group_of=side_free_name) -> tuple[np.ndarray, tuple]:
    """The confusion matrix with the classes of one group (default: left/right of a part) summed."""
    groups = list(dict.fromkeys(group_of(n) for n in names))
    index = np.array([groups.index(group_of(n)) for n in names])
    merged = np.zeros((len(groups), len(groups)), np.int64)
    np.add.at(merged, (index[:, None], index[None, :]), np.asarray(conf, np.int64))
    return merged, tuple(groups)
