"""mission/part_track.py: the part is followed when perception renames it."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from config.category import load_category
from mission.part_track import PartTracker

CAT = load_category()


@dataclass
class Det:
    instance_labels: np.ndarray


def frame(wheels: dict[str, tuple[int, int]]) -> Det:
    labels = np.zeros((120, 200), np.uint8)
    labels[30:90, 10:190] = CAT.instance_id("body")
    for name, (u, v) in wheels.items():
        cv2.circle(labels, (u, v), 12, CAT.instance_id(name), -1)
    return Det(labels)


def test_correct_labels_give_the_instance_mask_unchanged():
    t = PartTracker(CAT, "wheel_rb")
    for u in (50, 53, 56):
        d = frame({"wheel_rb": (u, 80), "wheel_rf": (150, 80)})
        assert np.array_equal(t.mask(d), d.instance_labels == CAT.instance_id("wheel_rb"))
    assert t.relabelled == 0


def test_a_renamed_part_is_followed_by_its_overlap_and_not_swapped_for_its_namesake():
    t = PartTracker(CAT, "wheel_rb")
    t.mask(frame({"wheel_rb": (50, 80), "wheel_rf": (150, 80)}))
    renamed = frame({"wheel_lf": (54, 80), "wheel_rf": (150, 80)})  # the close wheel now called lf
    m = t.mask(renamed)
    assert m is not None and m[80, 54] and not m[80, 150] and t.relabelled == 1
    swapped = frame({"wheel_rf": (57, 80), "wheel_rb": (150, 80)})  # and now the far one takes its name
    m = t.mask(swapped)
    assert m[80, 57] and not m[80, 150]


def test_nothing_of_the_class_near_the_last_mask_reacquires_the_named_instance_or_loses_it():
    t = PartTracker(CAT, "wheel_rb")
    t.mask(frame({"wheel_rb": (30, 80)}))
    m = t.mask(frame({"wheel_rb": (160, 80)}))  # jumped (a new view): the name is all there is
    assert m[80, 160]
    assert t.mask(frame({"wheel_lf": (40, 80)})) is None  # another wheel far from the last mask: not ours
    assert t.mask(Det(np.zeros((120, 200), np.uint8))) is None and t.last is not None
