"""Video faults where a field camera's appear: in the simulator's MJPEG stream (``sim serve --faults FILE``).

The real-time fault matrix (app/faults/faults_realtime.py) writes ``FILE`` (JSON, atomically) when a case's phase
comes; the simulator polls it and applies the newest fault to what its video server publishes:

- ``corrupt``: the JPEG's header segments overwritten with noise (a bad encoder or buffer): no decoder
  reads it;
- ``truncated``: the JPEG cut to 60 % of its length, the part's Content-Length telling the truth (a camera
  that sent what it had): libjpeg decodes the top and greys the rest, with only a warning;
- ``resize``: the frame scaled to twice the width and height (the camera reconfigured mid-flight);
- ``lag``: every frame published ``lag_s`` late, its capture stamp kept (a congested link or a buffering
  encoder); at the end the backlog is dropped and the stream is live again;
- ``stop``: nothing published (a stalled camera; the connection stays open).

Each fault lasts ``for_s`` wall-clock seconds from when the simulator read it (``null``: to the end).
``{"id": N, "video": KIND, "for_s": S, "lag_s": L}``; a new ``id`` starts a new fault. The simulator's
ground truth (frames, stamps, poses) is untouched: only the stream is faulty.
"""

from __future__ import annotations

import collections
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

KINDS = ("corrupt", "truncated", "resize", "lag", "stop")
POLL_S = 0.1  # the file is looked at this often
TRUNCATED_FRACTION = 0.6
CORRUPT_FROM, CORRUPT_TO = 2, 600  # the bytes after SOI that hold the tables and the frame header


@dataclass(frozen=True)
class VideoFault:
    kind: str
    started_s: float  # on the clock of the FaultFile
    for_s: float | None
    lag_s: float = 1.0

    def active(self, now_s: float) -> bool:
        return self.for_s is None or now_s < self.started_s + self.for_s


class FaultFile:
    """``poll()`` reads ``path`` when it changed (at most every ``POLL_S``); ``current(now_s)`` the fault on now."""

    def __init__(self, path: Path, clock: Callable[[], float] = time.monotonic):
        self.path, self._clock = Path(path), clock
        self._mtime: float | None = None
        self._next_poll_s = 0.0
        self._id = None
        self.fault: VideoFault | None = None
        self.log: list[dict] = []  # what was read, for the simulator's events

    def poll(self) -> VideoFault | None:
        now = self._clock()
        if now >= self._next_poll_s:
            self._next_poll_s = now + POLL_S
            try:
                mtime = self.path.stat().st_mtime
            except OSError:
                mtime = None
            if mtime is not None and mtime != self._mtime:
                self._mtime = mtime
                self._read(now)
        if self.fault is not None and not self.fault.active(now):
            self.log.append({"kind": "video_fault_cleared", "fault": self.fault.kind})
            self.fault = None
        return self.fault

    def _read(self, now_s: float) -> None:
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return  # half-written by someone not writing atomically: read it on its next change
        if not isinstance(doc, dict) or doc.get("id") == self._id:
            return
        self._id = doc.get("id")
        kind = doc.get("video")
        if kind not in KINDS:
            self.fault = None
            return
        self.fault = VideoFault(kind, now_s, doc.get("for_s"), float(doc.get("lag_s", 1.0)))
        self.log.append({"kind": "video_fault", "fault": kind, "for_s": self.fault.for_s})


class FaultyStream:
    """Between the simulator's frames and its MJPEG server: ``publish(rgb, stamp_s, item, fault, now_s)``
    returns ``[(EncodedFrame, item), ...]`` published now (none while stopped; the late ones while lagging)."""

    def __init__(self, server, seed: int = 0):
        self.server = server
        self.rng = np.random.default_rng(seed)
        self._late: collections.deque = collections.deque()  # (due_s, jpeg, stamp_s, item)

    def publish(self, rgb: np.ndarray | None, stamp_s: float, item, fault: VideoFault | None, now_s: float) -> list:
        out = []
        if fault is None or fault.kind != "lag":
            self._late.clear()  # a lag's backlog is dropped when it ends: the stream is live again
        if rgb is not None:
            kind = None if fault is None else fault.kind
            if kind == "stop":
                return out
            if kind == "resize":
                h, w = rgb.shape[:2]
                rgb = cv2.resize(rgb, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR)
            jpeg = self.server.encode(rgb)
            if kind == "corrupt":
                buf = bytearray(jpeg)
                end = min(CORRUPT_TO, len(buf))
                buf[CORRUPT_FROM:end] = self.rng.integers(0, 256, end - CORRUPT_FROM, dtype=np.uint8).tobytes()
                jpeg = bytes(buf)
            elif kind == "truncated":
                jpeg = jpeg[:int(TRUNCATED_FRACTION * len(jpeg))]
            if kind == "lag":
                self._late.append((now_s + fault.lag_s, jpeg, stamp_s, item))
            else:
                out.append((self.server.publish_jpeg(jpeg, stamp_s), item))
        while self._late and self._late[0][0] <= now_s:
            _, jpeg, stamp, late_item = self._late.popleft()
            out.append((self.server.publish_jpeg(jpeg, stamp), late_item))
        return out
