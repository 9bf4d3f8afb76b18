"""Loaders for the public sets the paper trained on: PASCAL-Part (parts) and PASCAL3D+ (keypoints).

- PASCAL-Part (Chen et al. 2014), ``Annotations_Part/NAME.mat``: ``anno.objects``
  with ``class``, ``mask`` and ``parts`` (``part_name``, ``mask``); the images
  are VOC's ``JPEGImages/NAME.jpg``. Part names map to our classes through
  ``config/datasets/pascal_car.yaml`` (fnmatch patterns); car pixels no part
  covers are ``uncovered`` (body).
- PASCAL3D+ (Xiang et al. 2014), ``Annotations/car_pascal/NAME.mat``:
  ``record.objects`` with ``class``, ``bbox`` (1-based, inclusive), ``viewpoint``
  and ``anchors`` (per keypoint ``location`` [x y], 1-based, empty when not
  annotated, and ``status``); images ``Images/car_pascal/NAME.jpg``. Its 12
  car keypoints map to ours; ours without a counterpart (the mirrors) are
  never visible.

Both give one :class:`~perception.datasets.synthetic.Sample` per car object,
usable by the training views. PASCAL-Part labels are semantic classes, so its
set carries a class-level category (instances = classes).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import scipy.io

from config import ConfigError
from config.category import Category, InstanceSpec, KeypointSpec, car_category
from config.loader import load_file

from .synthetic import Sample

MAPPING_FILE = Path(__file__).resolve().parents[2] / "config" / "datasets" / "pascal_car.yaml"


@dataclass(frozen=True)
class PascalPartMapping:
    object_class: str
    parts: dict[str, str]  # part_name pattern -> our class name
    uncovered: str = "body"


@dataclass(frozen=True)
class Pascal3DMapping:
    object_class: str
    keypoints: dict[str, str]  # anchor name -> our keypoint name
    visible_status: tuple[int, ...] = (1,)


@dataclass(frozen=True)
class PascalMapping:
    pascal_part: PascalPartMapping
    pascal3d: Pascal3DMapping


def load_mapping(path: str | Path | None = None, category: Category | None = None) -> PascalMapping:
    """The mapping YAML, checked against the category (an unknown class or keypoint names file and key)."""
    path = MAPPING_FILE if path is None else Path(path)
    mapping = load_file(PascalMapping, path)
    category = car_category() if category is None else category
    part = mapping.pascal_part
    for key, cls in [*((f"pascal_part.parts.{k}", v) for k, v in part.parts.items()),
                     ("pascal_part.uncovered", part.uncovered)]:
        if cls not in category.classes:
            raise ConfigError(str(path), key, f"unknown class {cls!r} (known: {', '.join(category.classes)})")
    for anchor, kp in mapping.pascal3d.keypoints.items():
        if kp not in category.keypoint_names:
            raise ConfigError(str(path), f"pascal3d.keypoints.{anchor}",
                              f"unknown keypoint {kp!r} (known: {', '.join(category.keypoint_names)})")
    return mapping


def class_level_category(category: Category) -> Category:
    """The category with one instance per class (for labels that do not tell which wheel)."""
    lut = {i.name: i.class_name for i in category.instances}
    return Category(classes=category.classes, instances=tuple(InstanceSpec(c, c) for c in category.classes),
                    keypoints=tuple(KeypointSpec(k.name, lut[k.instance]) for k in category.keypoints))


def _load_mat(path: Path) -> dict:
    try:
        return scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except (OSError, ValueError, NotImplementedError) as exc:
        raise ValueError(f"{path}: cannot read as a MATLAB .mat file: {exc}") from None


def _items(value) -> list:
    """A MATLAB struct array (squeezed by loadmat) as a list; [] for an empty one."""
    if value is None:
        return []
    if isinstance(value, np.ndarray):
        return list(value.ravel())
    return [value]


def _field(obj, name: str, path: Path):
    try:
        return getattr(obj, name)
    except AttributeError:
        raise ValueError(f"{path}: an object has no field {name!r}") from None


def _read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: missing or not an image")
    return image[..., ::-1].copy()


def _mask_box(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    ys, xs = np.nonzero(mask)
    return (float(xs.min()), float(ys.min()), float(xs.max()) + 1, float(ys.max()) + 1) if len(xs) else None


class _PerObjectSet:
    """Shared interface with SyntheticSet: ``len``, ``[i]`` -> Sample, ``record(i)``, ``car_names``, ``subset``."""

    category: Category

    def __init__(self, entries: list[dict]):
        self.entries = entries

    def __len__(self) -> int:
        return len(self.entries)

    def record(self, i: int) -> dict:
        return self.entries[i]

    def car_names(self) -> list[str]:
        return [e["image_name"] for e in self.entries]  # held-out splits keep an image's cars together

    def subset(self, indices: list[int]):
        sub = object.__new__(type(self))
        sub.__dict__.update(self.__dict__)
        sub.entries = [self.entries[i] for i in indices]
        return sub


class PascalPartSet(_PerObjectSet):
    """PASCAL-Part car objects -> semantic class labels of our category (one sample per car)."""

    has_masks, has_keypoints = True, False

    def __init__(self, root: str | Path, mapping: PascalMapping | None = None, category: Category | None = None,
                 image_dir: str = "JPEGImages"):
        self.root = Path(root)
        self.mapping = (mapping or load_mapping(category=category)).pascal_part
        self.category = class_level_category(category or car_category())
        self.image_dir = self.root / image_dir
        files = sorted((self.root / "Annotations_Part").glob("*.mat"))
        if not files:
            raise ValueError(f"{self.root / 'Annotations_Part'}: no .mat files (expected PASCAL-Part annotations)")
        entries = []
        for path in files:
            for j, box in enumerate(self._object_boxes(path)):
                entries.append({"file": path, "image_name": path.stem, "object": j, "bbox_px": box})
        super().__init__(entries)

    def _objects(self, path: Path) -> list:
        mat = _load_mat(path)
        if "anno" not in mat:
            raise ValueError(f"{path}: no 'anno' struct (not a PASCAL-Part annotation)")
        objs = _items(_field(mat["anno"], "objects", path))
        return [o for o in objs if str(_field(o, "class", path)) == self.mapping.object_class]

    def _object_boxes(self, path: Path) -> list:
        return [_mask_box(np.asarray(_field(o, "mask", path))) for o in self._objects(path)]

    def class_of_part(self, part_name: str, path: Path) -> int:
        for pattern, cls in self.mapping.parts.items():
            if fnmatch.fnmatchcase(part_name, pattern):
                return self.category.class_id(cls)
        raise ValueError(f"{path}: part {part_name!r} matches no pattern of pascal_part.parts in the mapping YAML")

    def labels_of(self, path: Path) -> np.ndarray:
        """(H, W) uint8 class labels of all the image's car objects (0 elsewhere)."""
        labels = None
        for obj in self._objects(path):
            mask = np.asarray(_field(obj, "mask", path)).astype(bool)
            if labels is None:
                labels = np.zeros(mask.shape, np.uint8)
            labels[mask] = self.category.class_id(self.mapping.uncovered)
            for part in _items(getattr(obj, "parts", None)):
                pmask = np.asarray(_field(part, "mask", path)).astype(bool)
                labels[pmask] = self.class_of_part(str(_field(part, "part_name", path)), path)
        return labels

    def __getitem__(self, i: int):
        e = self.entries[i]
        labels = self.labels_of(e["file"])
        rgb = _read_rgb(self.image_dir / f"{e['image_name']}.jpg")
        if rgb.shape[:2] != labels.shape:
            raise ValueError(f"{e['file']}: mask size {labels.shape[::-1]} differs from its image's")
        k = len(self.category.keypoints)
        return Sample(index=i, image_rgb=rgb, instance_labels=labels, keypoints_px=np.full((k, 2), np.nan),
                      keypoints_visible=np.zeros(k, bool), bbox_px=e["bbox_px"], car=e["image_name"])


class Pascal3DSet(_PerObjectSet):
    """PASCAL3D+ car objects -> our 14 keypoints (mapped ones visible by status) and the car's box."""

    has_masks, has_keypoints = False, True

    def __init__(self, root: str | Path, mapping: PascalMapping | None = None, category: Category | None = None,
                 subset_name: str = "car_pascal", skip_difficult: bool = True):
        self.root = Path(root)
        self.category = category or car_category()
        self.mapping = (mapping or load_mapping(category=self.category)).pascal3d
        self.image_dir = self.root / "Images" / subset_name
        files = sorted((self.root / "Annotations" / subset_name).glob("*.mat"))
        if not files:
            raise ValueError(f"{self.root / 'Annotations' / subset_name}: no .mat files (expected PASCAL3D+)")
        entries = []
        for path in files:
            mat = _load_mat(path)
            if "record" not in mat:
                raise ValueError(f"{path}: no 'record' struct (not a PASCAL3D+ annotation)")
            rec = mat["record"]
            image_name = Path(str(getattr(rec, "filename", path.stem + ".jpg"))).stem
            for j, obj in enumerate(_items(_field(rec, "objects", path))):
                if str(_field(obj, "class", path)) != self.mapping.object_class:
                    continue
                if skip_difficult and int(np.asarray(getattr(obj, "difficult", 0)).ravel()[:1].sum()):
                    continue
                entries.append({"file": path, "image_name": image_name, "object": j, **self._parse(obj, path)})
        super().__init__(entries)

    def _parse(self, obj, path: Path) -> dict:
        bbox = np.asarray(_field(obj, "bbox", path), float).ravel()
        if bbox.size != 4:
            raise ValueError(f"{path}: bbox: expected 4 numbers, got {bbox.size}")
        box = (bbox[0] - 1.0, bbox[1] - 1.0, bbox[2], bbox[3])  # 1-based inclusive -> 0-based, x1/y1 exclusive
        names = self.category.keypoint_names
        uv, visible = np.full((len(names), 2), np.nan), np.zeros(len(names), bool)
        anchors = getattr(obj, "anchors", None)
        for anchor, ours in self.mapping.keypoints.items():
            a = getattr(anchors, anchor, None)
            if a is None:
                continue
            loc = np.asarray(getattr(a, "location", []), float).ravel()
            status = np.asarray(getattr(a, "status", 0)).ravel()
            k = names.index(ours)
            if loc.size == 2:
                uv[k] = loc - 1.0
                visible[k] = bool(status.size) and int(status[0]) in self.mapping.visible_status
        view = getattr(obj, "viewpoint", None)
        viewpoint = {f: float(np.asarray(getattr(view, f)).ravel()[0]) for f in ("azimuth", "elevation", "distance")
                     if view is not None and np.asarray(getattr(view, f, [])).size}
        return {"bbox_px": tuple(float(v) for v in box), "keypoints_px": uv, "visible": visible,
                "viewpoint": viewpoint}

    def __getitem__(self, i: int):
        e = self.entries[i]
        rgb = _read_rgb(self.image_dir / f"{e['image_name']}.jpg")
        return Sample(index=i, image_rgb=rgb, instance_labels=None, keypoints_px=e["keypoints_px"].copy(),
                      keypoints_visible=e["visible"].copy(), bbox_px=e["bbox_px"], car=e["image_name"])
