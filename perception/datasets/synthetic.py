"""Reader of the synthetic training set written by ``mavinspect dataset synth``.

The format is ``docs/dataset-format.md``. This is a small reimplementation of
``sitl.datagen.dataset.read_info`` / ``read_samples`` (perception must not import sitl):
``dataset.json`` says what the set is, ``samples.jsonl`` has one line per image
(a last line without its newline is unfinished and ignored), ``images/`` holds
RGB JPEGs and ``labels/`` one-channel instance-id PNGs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from config.category import Category, InstanceSpec, KeypointSpec, car_category

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Sample:
    """One labelled image: RGB, instance labels, keypoints (category order) and the car's box."""

    index: int
    image_rgb: np.ndarray  # (H, W, 3) uint8
    instance_labels: np.ndarray | None  # (H, W) uint8 instance ids (0 = background); None: no masks
    keypoints_px: np.ndarray  # (K, 2) float; NaN where the keypoint is behind the camera
    keypoints_visible: np.ndarray  # (K,) bool
    bbox_px: tuple[float, float, float, float] | None  # (x0, y0, x1, y1), x1/y1 exclusive
    car: str  # the car's name (held-out splits are by car)


def read_info(folder: str | Path) -> dict:
    """``dataset.json`` of the set in ``folder``; a clear error when it is not a set."""
    path = Path(folder) / "dataset.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--data {folder}: no dataset.json (make a set with `mavinspect dataset synth`)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: malformed JSON: {exc}") from None
    if info.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version: expected {FORMAT_VERSION}, got {info.get('format_version')!r}")
    return info


def read_samples(folder: str | Path) -> list[dict]:
    """The sample records of a set, in order; a last line cut short by a crash is ignored."""
    path = Path(folder) / "samples.jsonl"
    try:
        lines = path.read_text().split("\n")
    except FileNotFoundError:
        raise ValueError(f"--data {folder}: no samples.jsonl") from None
    records = []
    for number, line in enumerate(lines[:-1], start=1):  # the part after the last newline is unfinished
        if not line:
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: line {number}: malformed JSON: {exc}") from None
    return records


def category_of(info: dict) -> Category:
    """The object category a set was labelled with (``dataset.json`` ``category``).

    Sets written before ``faces`` and ``small_parts`` were recorded (2026-12-20 to 12-21) lack them; a
    set labelled with the shipped car category's classes, instances and keypoints then takes them from
    it: without ``small_parts`` inference opens no focus window (perception/focus.py), and
    ``eval-perception`` on such a set scored a perception the flights do not fly."""
    cat = info["category"]
    labelled = Category(classes=tuple(cat["classes"]),
                        instances=tuple(InstanceSpec(i["name"], i["class_name"]) for i in cat["instances"]),
                        keypoints=tuple(KeypointSpec(k["name"], k["instance"]) for k in cat["keypoints"]),
                        faces={k: tuple(v) for k, v in (cat.get("faces") or {}).items()},
                        small_parts=tuple(cat.get("small_parts") or ()))
    if "small_parts" in cat or "faces" in cat:
        return labelled
    shipped = car_category()
    same = (labelled.classes, labelled.instances, labelled.keypoints) == (shipped.classes, shipped.instances,
                                                                         shipped.keypoints)
    return shipped if same else labelled


class SyntheticSet:
    """Random access to a synthetic set's samples; ``indices`` restricts it to a subset."""

    has_masks, has_keypoints = True, True

    def __init__(self, folder: str | Path, indices: list[int] | None = None):
        self.folder = Path(folder)
        self.info = read_info(self.folder)
        self.records = read_samples(self.folder)
        if not self.records:
            raise ValueError(f"--data {folder}: the set has no samples")
        self.category = category_of(self.info)
        self.indices = list(range(len(self.records))) if indices is None else list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def subset(self, indices: list[int]) -> SyntheticSet:
        """A view of the samples at positions ``indices`` of the whole set (files are not re-read)."""
        sub = object.__new__(SyntheticSet)
        sub.folder, sub.info, sub.records, sub.category = self.folder, self.info, self.records, self.category
        sub.indices = list(indices)
        return sub

    def record(self, i: int) -> dict:
        return self.records[self.indices[i]]

    def car_names(self) -> list[str]:
        """The car of every sample of this view, in order."""
        return [self.record(i)["car"]["name"] for i in range(len(self))]

    def __getitem__(self, i: int) -> Sample:
        rec = self.record(i)
        rgb = _imread(self.folder / rec["image"], cv2.IMREAD_COLOR)[..., ::-1].copy()
        labels = _imread(self.folder / rec["labels"], cv2.IMREAD_UNCHANGED)
        if labels.shape != rgb.shape[:2]:
            raise ValueError(f"{self.folder / rec['labels']}: size {labels.shape[::-1]} differs from its image's")
        kp = rec["keypoints"]
        uv = np.array([p if p is not None else (np.nan, np.nan) for p in kp["uv_px"]], dtype=np.float64)
        visible = np.array(kp["visible"], dtype=bool)
        box = tuple(float(v) for v in rec["bbox_px"]) if rec.get("bbox_px") else None
        return Sample(index=int(rec["index"]), image_rgb=rgb, instance_labels=labels, keypoints_px=uv.reshape(-1, 2),
                      keypoints_visible=visible, bbox_px=box, car=rec["car"]["name"])


def _imread(path: Path, flags: int) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise ValueError(f"{path}: missing or not an image")
    return image


def split_by_car(cars: list[str], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Train and held-out positions, holding out whole cars (shapes unseen in training).

    About ``val_fraction`` of the distinct cars (at least one, never all) go to
    the held-out side; with one car only, single samples are held out instead
    (a smoke set), always leaving at least one training sample.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"--val-fraction must be in [0, 1), got {val_fraction!r}")
    rng = np.random.default_rng(seed)
    names = sorted(set(cars))
    if val_fraction == 0.0 or len(cars) < 2:
        return list(range(len(cars))), []
    if len(names) >= 2:
        n_val = min(len(names) - 1, max(1, round(val_fraction * len(names))))
        held = set(rng.permutation(names)[:n_val].tolist())
        val = [i for i, c in enumerate(cars) if c in held]
    else:
        n_val = min(len(cars) - 1, max(1, round(val_fraction * len(cars))))
        val = sorted(rng.permutation(len(cars))[:n_val].tolist())
    train = [i for i in range(len(cars)) if i not in set(val)]
    return train, val
