"""Frames that repeat the previous one exactly are not perceived (a frozen stream), in every driver.

A camera's sensor noise makes two real frames differ in some pixel; a stream that stalls and re-sends
its last picture (an MJPEG server, a decoder holding its last frame) repeats it byte for byte, with
new stamps. Perceiving such a frame would give the mission the old view as if new (an image servo
keeps approaching what it saw). So a repeated frame is recorded but never perceived: the mission sees
no new result and holds back (mission/machine.py ``_guard``). Events: ``video_frozen`` at the first
repeat, ``video_unfrozen`` (with the count) at the next new frame.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


class RepeatedFrames:
    """``repeat(image, t_s) -> bool``: True when ``image`` equals the previous image, pixel for pixel."""

    def __init__(self, on_event: Callable[[dict], None] = lambda e: None):
        self._on_event = on_event
        self._last: np.ndarray | None = None
        self.repeats = 0  # in the current run of repeats
        self.total = 0

    def repeat(self, image: np.ndarray, t_s: float) -> bool:
        last, self._last = self._last, image
        same = last is not None and last.shape == image.shape and (last is image or np.array_equal(last, image))
        if same:
            self.total += 1
            self.repeats += 1
            if self.repeats == 1:
                self._on_event({"t_s": t_s, "kind": "video_frozen", "source": "runner"})
        elif self.repeats:
            self._on_event({"t_s": t_s, "kind": "video_unfrozen", "source": "runner", "repeated_frames": self.repeats})
            self.repeats = 0
        return same
