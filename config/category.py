"""An object category as data: semantic classes, render instances and keypoints.

``config/categories/car.yaml`` is the car's; ids are list positions (0 is the
background). The simulator, the mission and the CNNs all read it through
:func:`load_category`, so another category needs only another file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .loader import load_file


@dataclass(frozen=True)
class InstanceSpec:
    """A per-pixel label of the renders; ``class_name`` is its semantic class."""

    name: str
    class_name: str


@dataclass(frozen=True)
class KeypointSpec:
    """A keypoint, and the instance whose mask it lies on."""

    name: str
    instance: str


FACE_NAMES = ("front", "back", "left", "right")


@dataclass(frozen=True)
class Category:
    """Classes, instances and keypoints of an object category; ids are list positions.

    ``faces``: for each face of the object's hull (front, back, left, right in its own frame:
    x forward, y right) the keypoints that lie on it; the mission moves a face of its hull
    estimate to them (mission/controllers.py ``face_corrected_hull_world``). ``small_parts``:
    keypoints of parts small in the frame, which the CNN also segments on full-resolution
    windows (perception/focus.py)."""

    classes: tuple[str, ...]
    instances: tuple[InstanceSpec, ...]
    keypoints: tuple[KeypointSpec, ...]
    faces: dict[str, tuple[str, ...]] = field(default_factory=dict)
    small_parts: tuple[str, ...] = ()

    def __post_init__(self):
        for label, names in (("classes", self.classes), ("instances", self.instance_names),
                             ("keypoints", self.keypoint_names)):
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"{label}: duplicate names {dup}")
        for inst in self.instances:
            if inst.class_name not in self.classes:
                raise ValueError(f"instances: {inst.name}: unknown class_name {inst.class_name!r}")
        for kp in self.keypoints:
            if kp.instance not in self.instance_names:
                raise ValueError(f"keypoints: {kp.name}: unknown instance {kp.instance!r}")
        for face, names in self.faces.items():
            if face not in FACE_NAMES:
                raise ValueError(f"faces: unknown face {face!r} (faces: {', '.join(FACE_NAMES)})")
            unknown = [n for n in names if n not in self.keypoint_names]
            if unknown:
                raise ValueError(f"faces: {face}: unknown keypoint(s) {unknown}")
        unknown = [n for n in self.small_parts if n not in self.keypoint_names]
        if unknown:
            raise ValueError(f"small_parts: unknown keypoint(s) {unknown}")
        if not self.classes or self.classes[0] != "background" or self.instances[0].name != "background":
            raise ValueError("classes and instances must start with 'background' (id 0)")

    @property
    def instance_names(self) -> tuple[str, ...]:
        return tuple(i.name for i in self.instances)

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keypoints)

    def class_id(self, name: str) -> int:
        return _index(self.classes, name, "class")

    def instance_id(self, name: str) -> int:
        return _index(self.instance_names, name, "instance")

    def keypoint_id(self, name: str) -> int:
        return _index(self.keypoint_names, name, "keypoint")

    def class_of_instance(self, instance: str | int) -> int:
        """Semantic class id of an instance (given by name or id)."""
        i = instance if isinstance(instance, int) else self.instance_id(instance)
        return self.class_id(self.instances[i].class_name)

    def instance_to_class_lut(self) -> np.ndarray:
        """uint8 lookup table: ``class_labels = lut[instance_labels]``."""
        return np.array([self.class_of_instance(i) for i in range(len(self.instances))], np.uint8)

    def keypoint_of_instance(self, instance: str) -> str | None:
        """The first keypoint lying on ``instance`` (a part's 3D anchor), if any."""
        return next((k.name for k in self.keypoints if k.instance == instance), None)

    def keypoint_instance_ids(self) -> np.ndarray:
        """(K,) the instance id each keypoint lies on."""
        return np.array([self.instance_id(k.instance) for k in self.keypoints], dtype=int)


def _index(names: tuple[str, ...], name: str, what: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise KeyError(f"unknown {what} {name!r} (known: {', '.join(names)})") from None


def load_category(path: str | Path | None = None) -> Category:
    """The category from ``path`` (default: the shipped ``config/categories/car.yaml``)."""
    if path is None:
        return car_category()
    return load_file(Category, path)


@lru_cache(maxsize=1)
def car_category() -> Category:
    """The shipped car category (cached: it is immutable)."""
    return load_file(Category, Path(__file__).resolve().parent / "categories" / "car.yaml")
