"""Focus windows: stage 2 again at the frame's own resolution around small parts' keypoints.

The cascade (paper sec. 7.1.1) cuts the car from the frame and rescales it for stage 2. Close
to the car the car fills the frame and the crop shrinks it: at 640x480 the lite stage 2
(192 px) sees the frame at a quarter of its resolution, and a mirror 1.2 m away (~25 px wide,
often the body's colour) is 6 px wide there. Measured on a CNN flight's frame 1.2 m from a
coupe's mirror: no mirror pixel on the car crop, while stage 2 on a 80-160 px window around the
mirror keypoint finds 133-345 mirror pixels.

So when the car crop shrinks the frame by at least ``min_downscale``, stage 2 also runs on up
to ``max_windows`` square windows of ``window_px`` frame pixels centred on the most confident
keypoints of ``keypoints`` (the small parts), in the same batch as the car crop; a window
only adds its own part: where it gives a cell to the keypoint's class, its log-probabilities
replace the car crop's (elsewhere it lacks the context the car crop has: on the same frame,
pasting a whole window cuts a wheel it overlaps and flips the wheel's instance). A window sees too little of the
car to tell a left part from a right one, so the mass of a class and its mirror twin (e.g.
mirror_left / mirror_right) goes to the side of the keypoint that placed the window - the
keypoint network saw the whole car.

A window decides its part both ways (``own_part``): where it finds the part, and where the car crop
put the part (or its twin) but the window does not. A window that only adds makes every mask the
union of the low-resolution crop's and its own, and the crop spills a body-coloured mirror into the
door. Measured on 87 mirror and 69 headlight frames that lockstep CNN flights captured (random-24 cars
of `--seed 2000`, the 12 evaluation cars, 10 of those random cars under another sun), each re-run alone
(fusion reset): mask area within 25 % of the truth for 72 -> 90 % of the mirrors (within 10 %: 46 ->
69 %, median mask/true 1.07 -> 0.97) and 93 -> 96 % of the headlights (70 -> 81 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from config.loader import bounded

from .datasets.augment import mirror_permutation
from .models.common import CropBox

@dataclass(frozen=True)
class FocusConfig:
    """Stage-2 windows at full resolution around small parts (perception/focus.py)."""

    enabled: bool = True
    keypoints: tuple[str, ...] = ()  # keypoint names whose parts get a window; empty: the category's small_parts
    min_conf: float = bounded(0.5, lo=0.0, hi=1.0)
    # Windows only when the car crop's side is at least this many times stage 2's input.
    min_downscale: float = bounded(2.0, lo=1.0, hi=100.0)
    window_px: int = bounded(192, lo=16, hi=4096)  # frame pixels per window side
    max_windows: int = bounded(2, lo=0, hi=16)
    # A window also decides where its part is NOT: the cells the car crop gave to the part's class (or its
    # twin) and the window does not are the window's too (False: a window only adds its part; the car crop,
    # at a quarter of the resolution, then widens every mask it over-covers). See the module docstring.
    own_part: bool = True


class FocusPlanner:
    """Which windows to run for a frame, and how to fold a window's twin classes to one side."""

    def __init__(self, category, config: FocusConfig):
        self.config = config
        names = category.keypoint_names
        keypoints = config.keypoints or category.small_parts
        unknown = [k for k in keypoints if k not in names]
        if unknown:
            raise ValueError(f"focus.keypoints: unknown keypoint(s) {unknown} (category keypoints: {list(names)})")
        self.keypoint_ids = np.array([names.index(k) for k in keypoints], int)
        instances = category.instance_names
        self.class_of_keypoint = {
            int(i): category.class_of_instance(instances.index(category.keypoints[i].instance))
            for i in self.keypoint_ids}
        self.twin = mirror_permutation(category.classes)

    def windows(self, uv_px: np.ndarray, conf: np.ndarray, car_crop: CropBox, input_px: int,
                frame_wh: tuple[int, int]) -> list[tuple[CropBox, int]]:
        """(window, keypoint id) pairs, most confident first; none when the car crop is not shrunk enough."""
        c = self.config
        if not c.enabled or c.max_windows == 0 or car_crop.side_px < c.min_downscale * input_px:
            return []
        w, h = frame_wh
        order = sorted(self.keypoint_ids, key=lambda i: -float(conf[i]))
        chosen: list[tuple[CropBox, int]] = []
        for i in order:
            u, v = (float(x) for x in uv_px[i])
            if len(chosen) == c.max_windows or conf[i] < c.min_conf:
                break
            if not (np.isfinite(u) and np.isfinite(v) and 0 <= u < w and 0 <= v < h):
                continue
            if any(abs(u - (b.x0_px + b.side_px / 2)) < b.side_px / 4 and abs(v - (b.y0_px + b.side_px / 2))
                   < b.side_px / 4 for b, _ in chosen):
                continue  # already well inside a window
            half = c.window_px / 2.0
            chosen.append((CropBox(u - half, v - half, float(c.window_px)), int(i)))
        return chosen

    def fold_twins(self, log_probs: np.ndarray, keypoint_id: int, floor_log_p: float) -> tuple[np.ndarray, int]:
        """((C, h, w) log-probabilities with the keypoint's class absorbing its twin's mass, that class)."""
        keep = self.class_of_keypoint[keypoint_id]
        other = int(self.twin[keep])
        if other == keep:
            return log_probs, keep
        out = log_probs.copy()
        out[keep] = np.logaddexp(log_probs[keep], log_probs[other])
        out[other] = floor_log_p
        return out, keep
