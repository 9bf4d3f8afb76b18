"""The real-time runner's guards on a live video stream: which received frames it may perceive.

A frame is perceived only when it is fit to be taken for the present view:

- of the calibrated size: the intrinsics, the targets' areas and the recording are that size's, so a
  frame of another size is neither perceived nor recorded (``video_size`` on a change, counted in
  ``frames_wrong_size``); the mission sees a frame gap;
- on time: a lagging link or encoder delivers frames late with their capture stamps kept, and their
  results would be old news taken for new. The clock map (``runner_parts.ClockMap.late_s``) says how
  late; a frame later than ``max_frame_late_s`` is not perceived (``video_late`` / ``video_on_time``,
  counted in ``frames_late``). When the telemetry went silent as long as the video, the vehicle's side
  stalled (a simulator behind the wall clock): its frames are as new as its telemetry, so that step is
  forgiven (``video_stall``), not lateness.

The parts a source dropped as no whole image (``frames_bad``) are reported here too, as
``video_bad_frames`` when their count grew (at most 1 Hz). Repeated frames (a frozen stream) are
app/drivers/frame_guard.py's, shared by every driver; these guards exist only where a stream is live.
"""

from __future__ import annotations

import collections
import math
from typing import Callable

from control.geometry import PinholeCamera

from app.drivers.runner_parts import ClockMap


class StreamGuards:
    """``right_size(frame)`` and ``late(frame)`` for each received frame (after ``clock_map.observe``);
    ``telemetry_received(stamp_s)`` for each telemetry sample; ``bad_frames(now)`` each watcher period.
    Events go to ``event``, stamped with ``now()``."""

    def __init__(self, camera: PinholeCamera, video, clock_map: ClockMap, max_frame_late_s: float,
                 event: Callable[[dict], None], now: Callable[[], float]):
        self.camera, self.video, self.clock_map, self.max_frame_late_s = camera, video, clock_map, max_frame_late_s
        self.event, self.now = event, now
        self.frames_wrong_size = self.frames_late = 0
        self._was_late = False
        self._tel_last_s: float | None = None
        self._tel_gaps: collections.deque = collections.deque(maxlen=500)  # (receipt_s, gap_s), ~10 s
        self._last_size: tuple[int, int] | None = None
        self._bad_logged, self._bad_logged_s = 0, -math.inf

    def right_size(self, frame) -> bool:
        """A frame of another size than the camera's is not perceived nor recorded (the intrinsics, the
        targets' areas and the recording are the calibrated size's): dropped, counted, logged on change."""
        h, w = frame.image.shape[:2]
        size = (w, h)
        right = size == (self.camera.width_px, self.camera.height_px)
        if not right:
            self.frames_wrong_size += 1
        if size != self._last_size:
            if self._last_size is not None or not right:
                self.event({"t_s": self.now(), "kind": "video_size", "size_px": list(size),
                            "expected_px": [self.camera.width_px, self.camera.height_px],
                            "perceived": right})
            self._last_size = size
        return right

    def late(self, frame) -> bool:
        """A frame that came ``max_frame_late_s`` later than its stream showed possible (a lagging link or
        encoder; its capture stamp says so) is not perceived: its results would be old news taken for
        new. Counted, and logged when lateness starts and ends."""
        late = self.clock_map.late_s > self.max_frame_late_s
        if late and self._telemetry_stalled(self.clock_map.step_started_s, self.clock_map.late_s):
            # the vehicle's side went silent as long as the video: the simulator (or the whole link)
            # stalled, and its frames are as new as its telemetry: a clock that fell behind, not a lag
            self.event({"t_s": self.now(), "kind": "video_stall", "late_s": self.clock_map.late_s})
            self.clock_map.forgive()
            late = False
        self.frames_late += late
        if late != self._was_late:
            self._was_late = late
            self.event({"t_s": self.now(), "kind": "video_late" if late else "video_on_time",
                        "late_s": self.clock_map.late_s, "frame_index": frame.index})
        return late

    def telemetry_received(self, stamp_s: float) -> None:
        """One telemetry sample (its receipt stamp): its gap since the last new one is kept, ~10 s of them."""
        if math.isfinite(stamp_s) and stamp_s != self._tel_last_s:
            if self._tel_last_s is not None:  # receipt gaps of the telemetry: a stalled vehicle side
                self._tel_gaps.append((stamp_s, stamp_s - self._tel_last_s))
            self._tel_last_s = stamp_s

    def _telemetry_stalled(self, since_s: float | None, late_s: float) -> bool:
        """Telemetry was silent for at least half of ``late_s`` in the ``late_s + 0.5`` s before ``since_s``
        (monotonic receipt times, as the link stamps them)."""
        if since_s is None:
            return False
        lo = since_s - late_s - 0.5
        return any(gap >= 0.5 * late_s for t, gap in self._tel_gaps if lo <= t <= since_s + 0.1)

    def bad_frames(self, now: float) -> None:
        """Parts the video source dropped as no whole image: an event when their count grew (at most 1 Hz)."""
        bad = int(getattr(self.video, "frames_bad", 0) or 0)
        if bad > self._bad_logged and now >= self._bad_logged_s + 1.0:
            self.event({"t_s": now, "kind": "video_bad_frames", "count": bad,
                        "last": getattr(self.video, "last_bad", None)})
            self._bad_logged, self._bad_logged_s = bad, now
