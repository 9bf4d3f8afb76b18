"""Thin leakage cut off a small part's mask: a mirror or a lamp is one compact blob.

On close-ups the segmenters label a strip of the body along the edge a small part sits on as that
part: a mirror_l mask with a 5-10 px band along the car's shoulder line on either side of the mirror
(CNN flights over 24 random cars: 13 mirror_l captures at 0.53-0.72 % of the image true area for a
mask that read the 1 % target). Such a band is much thinner than the part itself. An opening of the
instance's mask by a disc whose radius is ``frac`` times the mask's largest inscribed radius (its
distance transform's maximum) keeps every region at least that thick, with the part's own shape, and
removes what is thinner; the removed pixels become ``fallback`` (body). The disc scales with the
part, so the rule has no size in pixels, and a mask too small to have a core (radius < 1 px) is
left alone.
"""

from __future__ import annotations

import cv2
import numpy as np


def open_thin(mask: np.ndarray, frac: float) -> np.ndarray:
    """``mask`` (H, W) bool opened by a disc of ``frac`` x its largest inscribed radius."""
    if frac <= 0 or not mask.any():
        return mask
    m = mask.astype(np.uint8)
    radius = frac * float(cv2.distanceTransform(m, cv2.DIST_L2, 3).max())
    if radius < 1.0:
        return mask
    r = int(round(radius))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.morphologyEx(m, cv2.MORPH_OPEN, disc).astype(bool)  # the frame's edge does not erode a part it cuts


def cut_thin_parts(labels: np.ndarray, instance_ids, frac: float, fallback: int) -> int:
    """Open each of ``instance_ids`` in ``labels`` (in place); returns how many pixels became ``fallback``.

    Each part is opened within its bounding box padded by more than the disc can reach (per frame, on
    the perception worker: a mirror is ~1 % of the grid); a ring of background then surrounds it
    wherever the frame does not cut it, so the inscribed radius and the opening are those of the
    whole frame."""
    if frac <= 0:
        return 0
    moved = 0
    h, w = labels.shape
    for i in instance_ids:
        mask = labels == i
        if not mask.any():
            continue
        x, y, bw, bh = cv2.boundingRect(mask.astype(np.uint8))
        pad = int(np.ceil(frac * min(bw, bh) / 2.0)) + 2  # > the disc's radius: frac x (inscribed radius <= half the box)
        y0, y1, x0, x1 = max(0, y - pad), min(h, y + bh + pad), max(0, x - pad), min(w, x + bw + pad)
        window = mask[y0:y1, x0:x1]
        cut = window & ~open_thin(window, frac)
        labels[y0:y1, x0:x1][cut] = fallback
        moved += int(cut.sum())
    return moved
