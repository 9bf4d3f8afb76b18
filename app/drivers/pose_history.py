"""Odometry poses by time, so that each frame is paired with the odometry at its capture time.

A frame reaches the mission after its camera and perception latency, while the drone has moved
on: the mission must use the pose the drone had when the frame was taken (docs/design.md "Pitfalls").
Every driver (lockstep, real time, replay) keeps one :class:`PoseHistory` of the telemetry and
asks it ``at(frame.stamp_s)``.
"""

from __future__ import annotations

import collections

import numpy as np

from control.geometry import wrap_angle
from control.types import PoseNed

KEEP_POSES_S = 3.0  # longer than any frame's camera + perception latency


class PoseHistory:
    """(t_s, PoseNed) of the last ``keep_s`` seconds; ``at(t)`` interpolates (yaw on the circle)."""

    def __init__(self, keep_s: float = KEEP_POSES_S, max_extrapolate_s: float = 0.2):
        self.keep_s, self.max_extrapolate_s = keep_s, max_extrapolate_s
        self._items: collections.deque[tuple[float, PoseNed]] = collections.deque()
        self._times: np.ndarray | None = None  # the items' times, built by ``at`` after a change

    def add(self, t_s: float, pose: PoseNed) -> None:
        if self._items and t_s <= self._items[-1][0]:
            return
        self._times = None
        self._items.append((float(t_s), pose))
        while self._items and self._items[0][0] < t_s - self.keep_s:
            self._items.popleft()

    def __len__(self) -> int:
        return len(self._items)

    def at(self, t_s: float) -> PoseNed | None:
        """The pose at ``t_s``; the nearest end within ``max_extrapolate_s`` outside the history, else None."""
        items = self._items
        if not items:
            return None
        if t_s <= items[0][0]:
            return items[0][1] if items[0][0] - t_s <= self.max_extrapolate_s else None
        if t_s >= items[-1][0]:
            return items[-1][1] if t_s - items[-1][0] <= self.max_extrapolate_s else None
        if self._times is None:
            self._times = np.fromiter((t for t, _ in items), float, len(items))
        i = int(np.searchsorted(self._times, t_s))
        (t0, a), (t1, b) = items[i - 1], items[i]
        w = (t_s - t0) / (t1 - t0)
        p = (1 - w) * a.position_m + w * b.position_m
        yaw = a.yaw_rad + w * float(wrap_angle(b.yaw_rad - a.yaw_rad))
        return PoseNed(float(p[0]), float(p[1]), float(p[2]), float(wrap_angle(yaw)))
