"""Guards of in-flight re-estimation against the CNN's mislabelled keypoints.

A CNN sometimes names a keypoint of the far side (a right wheel, a right mirror)
while the drone is on the near side: the mirror image of a visible one. Two-view
triangulation makes a point of it on the near side; the similarity fit then turns
the template ~90-180 degrees to explain it, and every vantage, corner waypoint and
the safety filter's hull move with it. Measured on held-out coupe flights
(the car's yaw and origin between consecutive ``hull`` events of their run folders): left-side
re-inductions that add ``mirror_r`` or ``wheel_rf`` turn the car by 85-178
degrees and move its centre ~2 m, enough for REVERSE_PBVS to fly through the
car's body. Correct re-inductions turn it by at most 18.5 degrees and move the
centre by at most 0.62 m (van_b, 32 re-inductions).

- :func:`hidden_keypoints`: a sighting is not kept when the camera stands beside the placed
  template (within its length, beyond its half-width) and the keypoint lies on the other side
  of its mid-plane: from beside the car the far side's wheels and mirrors are hidden. (A
  ray-through-the-convex-hull test hides too much: the hull's hood-to-roof face cuts the real
  car's concave hood, so a front view's windshield corners and mirrors come out hidden and even
  an oracle flight's fit, and its headlight, go wrong.)
- :class:`JumpGuard`: a re-induction that turns the car by more than
  ``max_yaw_jump_deg`` or moves its origin by more than ``max_shift_m`` is refused
  until the same placement (within those bounds of the first refused one) has been
  proposed for ``confirm_s`` seconds running: a mislabel comes and goes, a true
  correction stays.
"""

from __future__ import annotations

import numpy as np


def hidden_keypoints(induction, camera_centre, points) -> np.ndarray:
    """Which of ``points`` (world, a list of (3,) arrays or None) the placed template hides from a camera
    at ``camera_centre``: it stands beside the car and the point is on the far side (see the module
    docstring). A None point, or no induction: not hidden."""
    out = np.zeros(len(points), bool)
    have = [i for i, p in enumerate(points) if p is not None]
    if induction is None or not have:
        return out
    T, scale = induction.T_world_template, float(induction.scale)
    to_template = lambda p: (np.asarray(p, float) - T.t) @ T.R / scale  # noqa: E731 - R^T (p - t) / s
    hull = to_template(induction.hull_world_m)
    half_length, half_width = np.abs(hull[:, 0]).max(), np.abs(hull[:, 1]).max()
    c = to_template(camera_centre)
    if abs(c[0]) >= half_length or abs(c[1]) <= half_width:
        return out  # in front, behind, or over the car: both sides may be in view
    k = to_template(np.array([points[i] for i in have], float))
    out[have] = np.sign(k[:, 1]) == -np.sign(c[1])
    return out


def placement_change(old, new) -> tuple[float, float]:
    """(|yaw change| degrees, horizontal shift of the template origin, metres) between inductions."""
    d_yaw = (new.T_world_template.yaw - old.T_world_template.yaw + np.pi) % (2 * np.pi) - np.pi
    shift = np.linalg.norm(np.asarray(new.T_world_template.t)[:2] - np.asarray(old.T_world_template.t)[:2])
    return float(abs(np.degrees(d_yaw))), float(shift)


class JumpGuard:
    """Refuses sudden re-placements of the car unless they persist (see the module docstring)."""

    def __init__(self, max_yaw_jump_deg: float, max_shift_m: float, confirm_s: float):
        self.max_yaw_deg, self.max_shift_m, self.confirm_s = float(max_yaw_jump_deg), float(max_shift_m), float(confirm_s)
        self.candidate = None  # (first refused induction, since_s)

    def _within(self, a, b) -> bool:
        yaw, shift = placement_change(a, b)
        return yaw <= self.max_yaw_deg and shift <= self.max_shift_m

    def check(self, current, proposed, now_s: float) -> tuple[bool, dict]:
        """(accept, what to report). Off when ``max_yaw_jump_deg`` is 0; no current induction: accept."""
        if self.max_yaw_deg <= 0 or current is None or self._within(current, proposed):
            self.candidate = None
            return True, {}
        yaw, shift = placement_change(current, proposed)
        report = {"yaw_change_deg": round(yaw, 1), "shift_m": round(shift, 2)}
        if self.candidate is None or not self._within(self.candidate[0], proposed):
            self.candidate = (proposed, now_s)
        held_s = now_s - self.candidate[1]
        report["held_s"] = round(held_s, 2)
        if held_s >= self.confirm_s:
            self.candidate = None
            return True, report
        return False, report
