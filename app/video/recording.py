"""Recording a run's video with its stamps, and replaying it as a video source.

:class:`VideoRecorder` writes the frames plus a ``.frames.jsonl`` sidecar of
capture stamps, flushed per frame, so a run cut short keeps every stamp it
wrote; :class:`RecordedVideoSource` replays both as a :class:`app.video.video.VideoSource`.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import cv2

from app.video.video import Frame, VideoSourceError, _SourceBase, check_rgb


def sidecar_path(video_path: str | Path) -> Path:
    """``run/video.mp4`` -> ``run/video.frames.jsonl`` (one ``{"index", "stamp_s"}`` per frame)."""
    p = Path(video_path)
    return p.with_name(p.stem + ".frames.jsonl")


_FOURCC = {".avi": "MJPG", ".mp4": "mp4v", ".mkv": "MJPG"}


class VideoRecorder:
    """Record frames to a video file (``.avi`` MJPEG, ``.mp4`` MPEG-4, ``.mkv``) plus its
    :func:`sidecar_path` of stamps, flushed per frame so a cut run keeps its stamps.

    Prefer ``.avi`` or ``.mkv`` for runs: a process killed before :meth:`close`
    leaves them readable up to the last frames written (measured: 100 of 100 and
    95 of 100), while an unclosed ``.mp4`` (no index yet) cannot be opened at all.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]):
        self.path = Path(path)
        if self.path.suffix.lower() not in _FOURCC:
            raise ValueError(f"VideoRecorder: {self.path}: unsupported extension "
                             f"(use one of {', '.join(sorted(_FOURCC))})")
        if fps <= 0:
            raise ValueError(f"VideoRecorder: {self.path}: fps must be > 0, got {fps!r}")
        self.size = (int(size[0]), int(size[1]))  # (width_px, height_px), as OpenCV
        fourcc = cv2.VideoWriter_fourcc(*_FOURCC[self.path.suffix.lower()])
        self._writer = cv2.VideoWriter(str(self.path), fourcc, float(fps), self.size)
        if not self._writer.isOpened():
            raise VideoSourceError(self.path, "cv2.VideoWriter cannot open it for writing")
        self._sidecar = open(sidecar_path(self.path), "w")
        self._last: Frame | None = None
        self.frames_written = 0

    def write(self, frame: Frame) -> None:
        w, h = self.size
        img = check_rgb(frame.image, f"VideoRecorder: {self.path}: frame {frame.index}")
        if img.shape[:2] != (h, w):
            raise ValueError(f"VideoRecorder: {self.path}: frame {frame.index} is "
                             f"{img.shape[1]}x{img.shape[0]}, the recording is {w}x{h}")
        if self._last is not None and (frame.index <= self._last.index or frame.stamp_s < self._last.stamp_s):
            raise ValueError(f"VideoRecorder: {self.path}: frame {frame.index} (stamp {frame.stamp_s}) "
                             f"does not follow frame {self._last.index} (stamp {self._last.stamp_s})")
        self._writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        self._sidecar.write(json.dumps({"index": int(frame.index), "stamp_s": float(frame.stamp_s)}) + "\n")
        self._sidecar.flush()
        self._last = frame
        self.frames_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
            self._sidecar.close()

    def __enter__(self) -> "VideoRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NoVideoRecorder:
    """The null recorder: same calls, records nothing."""

    frames_written = 0

    def write(self, frame: Frame) -> None:
        pass

    def close(self) -> None:
        pass


class RecordedVideoSource(_SourceBase):
    """Replay a :class:`VideoRecorder` file: every frame in order, stamps and indices from
    the sidecar. Decoding runs in a worker thread, off the asyncio loop."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._cap: cv2.VideoCapture | None = None
        self._stamps: list[tuple[int, float]] = []
        self._n = 0
        self.frames_dropped = 0

    async def open(self) -> None:
        if self._cap is not None:
            return
        if not self.path.is_file():
            raise VideoSourceError(self.path, "no such video file")
        self._stamps = _read_sidecar(sidecar_path(self.path))
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise VideoSourceError(self.path, "cv2.VideoCapture cannot open it")

    async def __anext__(self) -> Frame:
        await self.open()
        ok, bgr = await asyncio.to_thread(self._cap.read)
        if not ok or bgr is None:
            raise StopAsyncIteration
        if self._n >= len(self._stamps):
            raise VideoSourceError(self.path, f"frame {self._n} has no line in "
                                              f"{sidecar_path(self.path).name}")
        index, stamp_s = self._stamps[self._n]
        self._n += 1
        return Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp_s, index)

    async def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._n = len(self._stamps)
        self._stamps = []


def _read_sidecar(path: Path) -> list[tuple[int, float]]:
    if not path.is_file():
        raise VideoSourceError(path, "sidecar of frame stamps not found")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            out.append((int(rec["index"]), float(rec["stamp_s"])))
        except (ValueError, KeyError, TypeError) as exc:
            raise VideoSourceError(path, f"line {n}: expected {{\"index\", \"stamp_s\"}}: {exc}") from None
    return out
