"""Approach a part by its keypoint while its mask is not seen yet (Part-IBVS's coarse phase).

Part-IBVS (paper sec. 7.2) servos on the part's mask: its centroid to the image centre, its
area to A*. From a side's vantage a mirror is a few pixels wide, often the body's colour,
and a CNN does not segment it there (measured in a CNN flight of the coupe: mirror_l's keypoint
at confidence 0.81 at the vantage, ~4 m away, but no mirror pixel; without the guide the part is
lost within 1.5 s and skipped). The keypoint network does find it
(on the car crop, sec. 5.1), so until the mask appears the servo follows the keypoint:

- the guide is a disc centred on the keypoint whose area is the part's A* scaled by
  ``(standoff_m / Z)^2``, with ``Z`` the reconstruction's depth of the part; servoing it to A*
  with the same IBVS law centres the keypoint and brings the camera to ``standoff_m``, with
  the same approach-speed cap as the real mask;
- at the standoff (within ``standoff_tol_m``) there is no guide any more: the mask must
  have appeared by then, or Part-IBVS's perception-lost timer runs out as before
  (PERCEPTION_LOST: hover, back off, retry, skip) - the guide never keeps the drone near a
  part it cannot see;
- a guided frame never counts toward convergence: only the part's own mask captures it;
- nor does a mask whose centroid lies farther from the part's confident keypoint than
  ``max_keypoint_offset`` equivalent radii (``keypoint_disagrees``): the centre of a convex part
  projects inside its silhouette, so a mask beside the keypoint is a fragment of the part.
  Measured in a lockstep CNN flight (a stage 2 fine-tuned on focus windows), such fragments are
  what gets captured without this check: a 0.97 % mask of a mirror covering 3.3 % of the frame,
  its true centroid 0.26 half-images off centre; a headlight on 1.86 % of 2.69 %.

With the oracle a visible part always has its mask, so the guide is not used.
"""

from __future__ import annotations

import cv2
import numpy as np

from .plan import KeypointGuideConfig


class KeypointGuide:
    """The guide disc of one part instance (None when the part has no keypoint)."""

    def __init__(self, category, instance_name: str, config: KeypointGuideConfig):
        self.instance_name, self.config = instance_name, config
        name = category.keypoint_of_instance(instance_name)
        self.keypoint = None if name is None else category.keypoint_id(name)

    def keypoint_disagrees(self, detections, mask: np.ndarray, expected_uv=None) -> bool:
        """Whether the part's confident keypoint lies farther than ``max_keypoint_offset`` equivalent
        radii from the centroid of ``mask`` (False without the check, a keypoint, or a mask).

        ``expected_uv``: where the mission's 3D estimate of the part (its triangulated keypoint, else
        the placed template's) projects in this frame. When given, the keypoint overrules the mask
        only if it lies nearer that projection than the mask's centroid does: the estimate, made from
        many frames, is the witness between the two. Close to a car the keypoint network does err by
        more than a part: a random SUV's right mirror, centred at the target area for 34 s, its mask
        on the mirror, was vetoed on every frame while the network put mirror_r 115 px above it on the
        A-pillar (confidence 0.65) and wheel_rf on the mirror (0.62)."""
        c = self.config
        if c.max_keypoint_offset <= 0 or self.keypoint is None or mask is None:
            return False
        if float(detections.keypoint_conf[self.keypoint]) < c.min_conf:
            return False
        u, v = (float(x) for x in detections.keypoints_px[self.keypoint])
        ys, xs = np.nonzero(mask)
        if not (np.isfinite(u) and np.isfinite(v)) or len(xs) == 0:
            return False
        radius = np.sqrt(len(xs) / np.pi)
        cu, cv = float(xs.mean()), float(ys.mean())
        if np.hypot(u - cu, v - cv) <= c.max_keypoint_offset * radius:
            return False
        if expected_uv is None or not np.all(np.isfinite(expected_uv)):
            return True
        eu, ev = (float(x) for x in expected_uv)
        return bool(np.hypot(u - eu, v - ev) < np.hypot(cu - eu, cv - ev))

    def mask(self, detections, depth_m: float, area_pct: float) -> np.ndarray | None:
        """The disc for these detections at the part's depth ``depth_m``, or None (no confident
        keypoint in the image, guide off, or the standoff reached)."""
        c = self.config
        if not c.enabled or self.keypoint is None or depth_m <= c.standoff_m + c.standoff_tol_m:
            return None
        if float(detections.keypoint_conf[self.keypoint]) < c.min_conf:
            return None
        u, v = (float(x) for x in detections.keypoints_px[self.keypoint])
        w, h = detections.image_size
        if not (np.isfinite(u) and np.isfinite(v) and 0 <= u < w and 0 <= v < h):
            return None
        area_px = area_pct / 100.0 * w * h * (c.standoff_m / depth_m) ** 2
        radius = max(1, int(round(np.sqrt(area_px / np.pi))))
        disc = np.zeros((h, w), np.uint8)
        cv2.circle(disc, (int(round(u)), int(round(v))), radius, 1, thickness=-1)
        return disc.astype(bool)
