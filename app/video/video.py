"""Video sources: async iterators of timestamped RGB frames.

Every source is used the same way::

    async with OpenCvVideoSource("http://127.0.0.1:8554/video") as source:
        async for frame in source:          # Frame(image RGB uint8, stamp_s, index)
            ...

Implementations:
- :class:`OpenCvVideoSource`: anything ``cv2.VideoCapture`` opens with FFmpeg
  (MJPEG over HTTP, RTSP, ``udp://...`` MPEG-TS, a file) or a device index,
  read on a background thread so the asyncio loop never blocks.
- :class:`app.video.video_mjpeg.MjpegVideoSource`: the simulator's MJPEG stream read natively,
  so each frame keeps its capture stamp (the ``X-Timestamp`` part header).
- :class:`ArrayVideoSource`: frames in memory (lockstep runs, tests).
- :class:`app.video.recording.RecordedVideoSource`: a run's video file with its
  ``.frames.jsonl`` sidecar of stamps, as :class:`app.video.recording.VideoRecorder` writes them.

Real time (``realtime=True``): the newest frame wins; frames the consumer was
too slow for are dropped and counted (``frames_dropped``). Otherwise every
frame is delivered in order and the reader waits for the consumer.
"""

from __future__ import annotations

import asyncio
import collections
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, AsyncIterator, Callable, Iterable, Protocol, runtime_checkable

import cv2
import numpy as np

# FFmpeg demuxer options that cut buffering on live streams (OpenCV reads this variable at open).
LOW_DELAY_FFMPEG_OPTIONS = "fflags;nobuffer|flags;low_delay"
_ENV_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class Frame:
    """One video frame: ``image`` (H, W, 3) uint8 **RGB**.

    ``stamp_s`` is the capture time on the source's clock when the source
    carries it (the simulator's stream, a recording, a file's timeline),
    otherwise the receive time on ``time.monotonic()``. ``index`` counts the
    source's frames, so gaps show frames dropped upstream or here.
    """

    image: np.ndarray
    stamp_s: float
    index: int


class VideoSourceError(RuntimeError):
    """A video source cannot be opened or read; the message names its URL or path."""

    def __init__(self, url: Any, message: str):
        self.url = url
        super().__init__(f"video source {url!s}: {message}")


@runtime_checkable
class VideoSource(Protocol):
    """An async iterator of :class:`Frame` with ``async close()``; usable in ``async with``."""

    def __aiter__(self) -> AsyncIterator[Frame]: ...

    async def __anext__(self) -> Frame: ...

    async def close(self) -> None: ...

    async def __aenter__(self) -> "VideoSource": ...

    async def __aexit__(self, *exc) -> None: ...


def check_rgb(image: Any, where: str) -> np.ndarray:
    """The image as an (H, W, 3) uint8 array, or a ValueError naming ``where``."""
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"{where}: expected an (H, W, 3) uint8 RGB image, got {arr.shape} {arr.dtype}")
    return arr


class _SourceBase:
    """``async with`` / ``async for`` plumbing shared by every source."""

    async def open(self) -> None:
        pass

    async def close(self) -> None:
        pass

    async def __aenter__(self):
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    def __aiter__(self):
        return self


# --- frames from a reader thread --------------------------------------------------------------


class _Mailbox:
    """Frames from a reader thread to the asyncio loop.

    Real time: one slot, a newer frame replaces an unread one (a drop).
    Otherwise: a FIFO of ``capacity`` frames; the reader thread waits when full.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, realtime: bool, capacity: int = 4):
        self._loop = loop
        self._realtime = realtime
        self._capacity = 1 if realtime else capacity
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._event = asyncio.Event()
        self._end: BaseException | None = None
        self._ended = False
        self.dropped = 0

    def put(self, frame: Frame) -> bool:
        """From the reader thread; False when the consumer has gone."""
        with self._cond:
            if self._realtime:
                self.dropped += len(self._items)
                self._items.clear()
            else:
                self._cond.wait_for(lambda: self._ended or len(self._items) < self._capacity)
            if self._ended:
                return False
            self._items.append(frame)
        self._wake()
        return True

    def finish(self, error: BaseException | None = None) -> None:
        """From either side: no more frames (after those queued); ``error`` is raised at the end."""
        with self._cond:
            if not self._ended:
                self._ended, self._end = True, error
            self._cond.notify_all()
        self._wake()

    async def get(self) -> Frame:
        while True:
            with self._cond:
                if self._items:
                    self._cond.notify_all()
                    return self._items.popleft()
                if self._ended:
                    if self._end is not None:
                        raise self._end
                    raise StopAsyncIteration
                self._event.clear()
            await self._event.wait()

    def _wake(self) -> None:
        try:
            self._loop.call_soon_threadsafe(self._event.set)
        except RuntimeError:  # the loop is closed: nobody is waiting any more
            pass


class _ThreadedSource(_SourceBase):
    """A source whose frames come from ``_run(opened)`` on a daemon thread."""

    name = "video"

    def __init__(self, url: Any, realtime: bool, open_timeout_s: float):
        self.url = url
        self.realtime = realtime
        self.open_timeout_s = float(open_timeout_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mailbox: _Mailbox | None = None
        self._opened: asyncio.Future | None = None
        self.frames_read = 0
        self.frames_bad = 0  # parts dropped as no whole image (sources that can tell)
        self.last_bad: str | None = None

    @property
    def frames_dropped(self) -> int:
        return self._mailbox.dropped if self._mailbox else 0

    async def open(self) -> None:
        if self._thread is not None:
            return
        loop = asyncio.get_running_loop()
        self._mailbox = _Mailbox(loop, self.realtime)
        self._opened = loop.create_future()
        self._thread = threading.Thread(target=self._main, args=(loop,), daemon=True,
                                        name=f"{self.name}:{self.url}")
        self._opened.add_done_callback(lambda f: f.cancelled() or f.exception())  # retrieved, even late
        self._thread.start()
        try:
            await asyncio.wait_for(asyncio.shield(self._opened), self.open_timeout_s)
        except asyncio.TimeoutError:
            await self.close()  # an open stuck in a driver cannot be joined: the daemon thread is left
            raise VideoSourceError(self.url, f"not opened within {self.open_timeout_s:g} s") from None
        except VideoSourceError:
            await self.close()
            raise

    async def __anext__(self) -> Frame:
        if self._thread is None:
            await self.open()
        return await self._mailbox.get()

    async def close(self) -> None:
        """Stop the reader and join its thread (it ends within the read timeout). Idempotent."""
        self._stop.set()
        if self._mailbox is not None:
            self._mailbox.finish()
        if self._thread is not None and self._opened.done():  # an unopened reader is left behind
            await asyncio.to_thread(self._thread.join)

    def _main(self, loop: asyncio.AbstractEventLoop) -> None:
        def opened(error: BaseException | None = None) -> None:
            def resolve():
                if not self._opened.done():
                    self._opened.set_exception(error) if error else self._opened.set_result(True)
            try:
                loop.call_soon_threadsafe(resolve)
            except RuntimeError:
                pass
        try:
            self._run(opened)
        except VideoSourceError as exc:
            opened(exc)
            self._mailbox.finish(exc)
        except Exception as exc:  # noqa: BLE001 (the reader thread must report, not die silently)
            err = VideoSourceError(self.url, f"read failed: {exc!r}")
            opened(err)
            self._mailbox.finish(err)
        else:
            self._mailbox.finish()

    def _emit(self, image_rgb: np.ndarray, stamp_s: float, index: int | None = None) -> bool:
        frame = Frame(image_rgb, float(stamp_s), self.frames_read if index is None else index)
        self.frames_read += 1
        return self._mailbox.put(frame)

    def _run(self, opened: Callable[..., None]) -> None:
        raise NotImplementedError


# --- OpenCV / FFmpeg ------------------------------------------------------------------------


class OpenCvVideoSource(_ThreadedSource):
    """Any ``cv2.VideoCapture`` URL (FFmpeg backend) or a device index, read on a thread.

    ``realtime`` defaults to True for streams and devices and to False for a
    file on disk (a file is read as fast as the consumer takes it, every frame,
    stamped on its own timeline). Stream frames are stamped at receipt on
    ``clock`` minus ``latency_s`` (the camera-to-receipt delay, when known).
    ``low_delay`` sets FFmpeg's ``nobuffer``/``low_delay`` flags unless the
    user set ``OPENCV_FFMPEG_CAPTURE_OPTIONS`` already. ``decode_threads``
    (0: FFmpeg's choice) matters more: frame-threaded decoding holds each frame
    back by (threads - 1) frames. Measured on loopback, 30 fps 640x480 (2 cores):
    MJPEG over HTTP ~8 ms median either way; UDP MPEG-TS (MPEG-4) 101 ms with
    FFmpeg's threads, 67 ms with 1 thread (two frames of demuxer/parser delay
    remain), and ``low_delay`` changed neither by more than 1 ms.
    """

    name = "opencv"

    def __init__(self, url: str | int, *, realtime: bool | None = None, open_timeout_s: float = 5.0,
                 read_timeout_s: float = 5.0, low_delay: bool = True, buffer_size: int = 1,
                 decode_threads: int = 1, latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic):
        self._device = _as_device_index(url)
        self._is_file = self._device is None and Path(str(url)).is_file()
        super().__init__(url, (not self._is_file) if realtime is None else realtime, open_timeout_s)
        self.read_timeout_s = float(read_timeout_s)
        self.low_delay = low_delay
        self.buffer_size = int(buffer_size)
        self.decode_threads = int(decode_threads)
        self.latency_s = float(latency_s)
        self._clock = clock

    def _capture(self) -> cv2.VideoCapture:
        if self._device is not None:
            return cv2.VideoCapture(self._device)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000),
                  cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000)]
        if self.decode_threads > 0:
            params += [cv2.CAP_PROP_N_THREADS, self.decode_threads]
        if not self.low_delay or "OPENCV_FFMPEG_CAPTURE_OPTIONS" in os.environ:
            return cv2.VideoCapture(str(self.url), cv2.CAP_FFMPEG, params)
        with _ENV_LOCK:  # the variable is process-wide: set it only around this open
            os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = LOW_DELAY_FFMPEG_OPTIONS
            try:
                return cv2.VideoCapture(str(self.url), cv2.CAP_FFMPEG, params)
            finally:
                del os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"]

    def _run(self, opened) -> None:
        t0 = time.monotonic()
        cap = self._capture()
        try:
            if not cap.isOpened():
                # FFmpeg gives up at the same open timeout as ours: a server that never answered is
                # reported as that, whichever of the two timeouts a loaded machine fires first
                if time.monotonic() - t0 >= 0.9 * self.open_timeout_s and not self._is_file and self._device is None:
                    raise VideoSourceError(self.url, f"not opened within {self.open_timeout_s:g} s")
                raise VideoSourceError(self.url, "cv2.VideoCapture cannot open it")
            if self.buffer_size > 0:
                cap.set(cv2.CAP_PROP_BUFFERSIZE, self.buffer_size)  # honoured by some backends only
            opened()
            while not self._stop.is_set():
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    return  # end of stream
                if bgr.ndim == 2:
                    bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
                stamp_s = (cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if self._is_file
                           else self._clock() - self.latency_s)
                if not self._emit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp_s):
                    return
        finally:
            cap.release()


def _as_device_index(url: str | int) -> int | None:
    if isinstance(url, int) and not isinstance(url, bool):
        return url
    return int(url) if isinstance(url, str) and url.isdigit() else None


# --- in memory ---------------------------------------------------------------------------------


class ArrayVideoSource(_SourceBase):
    """Frames from a list or generator: each item a :class:`Frame`, an RGB array, or
    ``(rgb, stamp_s)``. Arrays without a stamp get ``index / rate_hz``. Lockstep: every
    frame in order, nothing dropped."""

    def __init__(self, frames: Iterable[Any], rate_hz: float = 30.0):
        if rate_hz <= 0:
            raise ValueError(f"ArrayVideoSource: rate_hz must be > 0, got {rate_hz!r}")
        self._it = iter(frames)
        self.rate_hz = float(rate_hz)
        self._n = 0
        self._closed = False
        self.frames_dropped = 0

    async def __anext__(self) -> Frame:
        if self._closed:
            raise StopAsyncIteration
        try:
            item = next(self._it)
        except StopIteration:
            raise StopAsyncIteration from None
        frame = self._as_frame(item)
        self._n += 1
        return frame

    def _as_frame(self, item: Any) -> Frame:
        where = f"ArrayVideoSource: frame {self._n}"
        if isinstance(item, Frame):
            return Frame(check_rgb(item.image, where), item.stamp_s, item.index)
        if isinstance(item, tuple) and len(item) == 2:
            return Frame(check_rgb(item[0], where), float(item[1]), self._n)
        return Frame(check_rgb(item, where), self._n / self.rate_hz, self._n)

    async def close(self) -> None:
        self._closed = True
        close = getattr(self._it, "close", None)  # a generator's finally runs now
        if close is not None:
            close()


# --- recorded runs -----------------------------------------------------------------------------
