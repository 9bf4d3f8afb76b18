"""Keep hold of the part being servoed on when perception mislabels which instance it is.

Part-IBVS (paper sec. 7.2) asks for one instance, e.g. ``wheel_rb``. A CNN names
instances from keypoints (perception/instances.py), and at close range, with only
part of the car in the crop, it cannot always tell the right rear wheel from the
left front one (measured in a ``mavinspect sim --perception cnn`` flight: 0.6 m from
``wheel_rb`` the network called it ``wheel_lf`` and the mission lost the part). The
tracker follows the part from frame to frame instead:

- while the requested instance's mask overlaps the last mask (or there is no last
  mask yet), it is the part, whole, exactly as the perception gave it;
- otherwise the part is the connected component of the same class (any instance of
  it: a wheel is a wheel) that overlaps the last mask most;
- if nothing of the class overlaps, the requested instance's own mask (re-acquired
  after a jump), or nothing.

With correct labels (the oracle) the first rule always holds, so nothing changes.
"""

from __future__ import annotations

import cv2
import numpy as np


class PartTracker:
    """The mask of one part instance across frames (see the module docstring)."""

    def __init__(self, category, instance_name: str):
        self.instance_name = instance_name
        self.instance_id = category.instance_id(instance_name)
        class_name = category.instances[self.instance_id].class_name
        self.class_ids = np.array([i for i, inst in enumerate(category.instances) if inst.class_name == class_name])
        self.last: np.ndarray | None = None
        self.relabelled = 0  # frames where the part was followed under another instance's name

    def mask(self, detections) -> np.ndarray | None:
        """The part's mask in these detections, or None when it is not seen."""
        labels = np.asarray(detections.instance_labels)
        own = labels == self.instance_id
        if self.last is None or self.last.shape != own.shape or (own & self.last).any():
            found = own if own.any() else None
        else:
            found = self._follow(np.isin(labels, self.class_ids))
            if found is not None:
                self.relabelled += 1
            elif own.any():
                found = own
        if found is not None:
            self.last = found
        return found

    def _follow(self, same_class: np.ndarray) -> np.ndarray | None:
        """The component of ``same_class`` overlapping the last mask most, or None."""
        if not (same_class & self.last).any():
            return None
        n, comps = cv2.connectedComponents(same_class.astype(np.uint8), connectivity=8)
        overlap = np.bincount(comps[self.last], minlength=n)
        overlap[0] = 0
        return comps == int(overlap.argmax())
