"""The app's video sources (app/video/video.py, app/video/video_mjpeg.py, app/video/recording.py).

One contract test runs against every VideoSource implementation; the others
check the real-time sources' newest-frame policy, the recorder's sidecar and
the recorded runs, the errors naming their URL or file, and the native MJPEG
reader's stamps, broken JPEGs and first-frame wait. The MJPEG server itself is
tests/integration/test_video_server.py's.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading

import cv2
import numpy as np
import pytest

from app.video.recording import NoVideoRecorder, RecordedVideoSource, VideoRecorder, sidecar_path
from app.video.video import ArrayVideoSource, Frame, OpenCvVideoSource, VideoSource, VideoSourceError
from app.video.video_mjpeg import MjpegVideoSource
from sitl.video.video_latency import read_counter
from sitl.video.video_server import MjpegServer
from video_frames import H, W, frames_list


class LivePublisher:
    """Publishes ``count`` frames at ``rate_hz`` from a thread, then stops the server."""

    def __init__(self, server: MjpegServer, count: int, rate_hz: float = 30.0, wait_client_s: float = 5.0):
        self.server, self.count, self.period_s = server, count, 1.0 / rate_hz
        self.wait_client_s = wait_client_s
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        stop = threading.Event()
        for _ in range(int(self.wait_client_s / 0.01)):  # the stream starts when someone watches
            if self.server.client_stats():
                break
            stop.wait(0.01)
        for f in frames_list(self.count):
            self.server.publish(f.image, f.stamp_s)
            stop.wait(self.period_s)
        self.server.stop()


def _recorded(tmp_path, ext):
    path = tmp_path / f"video.{ext}"
    with VideoRecorder(path, fps=30.0, size=(W, H)) as rec:
        for f in frames_list(12):
            rec.write(f)
    return RecordedVideoSource(path), None


def _opencv_file(tmp_path):
    path = tmp_path / "video.avi"
    with VideoRecorder(path, fps=30.0, size=(W, H)) as rec:
        for f in frames_list(12):
            rec.write(f)
    return OpenCvVideoSource(str(path)), None


def _live(source_cls):
    def make(tmp_path):
        server = MjpegServer(port=0).start()
        pub = LivePublisher(server, count=20)
        pub.thread.start()
        return source_cls(server.url), pub
    return make


SOURCES = {
    "array": lambda tmp_path: (ArrayVideoSource(frames_list(12)), None),
    "array-generator": lambda tmp_path: (ArrayVideoSource(f.image for f in frames_list(12)), None),
    "recorded-avi": lambda tmp_path: _recorded(tmp_path, "avi"),
    "recorded-mp4": lambda tmp_path: _recorded(tmp_path, "mp4"),
    "opencv-file": _opencv_file,
    "opencv-mjpeg-stream": _live(OpenCvVideoSource),
    "native-mjpeg-stream": _live(MjpegVideoSource),
}


@pytest.mark.parametrize("kind", sorted(SOURCES))
def test_video_source_contract(kind, tmp_path):
    """Every source: RGB frames, increasing index, non-decreasing stamps, ends, closes cleanly."""
    source, publisher = SOURCES[kind](tmp_path)
    assert isinstance(source, VideoSource)

    async def consume():
        got = []
        async with source:
            async for frame in source:
                got.append(frame)
        await source.close()  # idempotent
        return got

    got = asyncio.run(asyncio.wait_for(consume(), timeout=20))
    if publisher is not None:
        publisher.thread.join(5)
    assert len(got) >= 3
    for f in got:
        assert f.image.dtype == np.uint8 and f.image.shape == (H, W, 3)
        r, g, b = f.image[80:, :].reshape(-1, 3).mean(0)
        assert r > 180 and g < 70 and b < 70, "frames must be RGB, not BGR"
    indices = [f.index for f in got]
    stamps = [f.stamp_s for f in got]
    assert all(b > a for a, b in zip(indices, indices[1:]))
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))
    counters = [read_counter(f.image, block_px=8) for f in got]
    assert None not in counters and counters == sorted(set(counters))


@pytest.mark.parametrize("kind", ["array", "recorded-avi", "opencv-mjpeg-stream"])
def test_video_source_close_stops_iteration(kind, tmp_path):
    source, publisher = SOURCES[kind](tmp_path)

    async def run():
        async with source:
            first = await source.__anext__()
        with pytest.raises(StopAsyncIteration):
            await source.__anext__()
        return first

    assert asyncio.run(asyncio.wait_for(run(), timeout=20)).image.shape == (H, W, 3)
    if publisher is not None:
        publisher.thread.join(5)


@pytest.mark.parametrize("cls", [OpenCvVideoSource, MjpegVideoSource])
def test_realtime_source_gives_newest_frame_to_slow_consumer(cls):
    server = MjpegServer(port=0).start()
    pub = LivePublisher(server, count=60, rate_hz=60.0)
    pub.thread.start()

    async def slow_consumer():
        got = []
        async with cls(server.url) as source:
            async for frame in source:
                got.append(frame)
                await asyncio.sleep(0.1)  # a 10 Hz consumer of a 60 Hz stream
        return got, source.frames_dropped

    got, dropped = asyncio.run(asyncio.wait_for(slow_consumer(), timeout=20))
    pub.thread.join(5)
    counters = [read_counter(f.image, block_px=8) for f in got]
    assert dropped > 0 and len(got) < 30
    assert counters == sorted(set(counters)) and max(np.diff(counters)) > 2


def test_recorded_keeps_stamps_and_indices(tmp_path):
    path = tmp_path / "run.avi"
    src = [Frame(f.image, 100.0 + 0.05 * i * i, 3 * i) for i, f in enumerate(frames_list(6))]
    with VideoRecorder(path, fps=20.0, size=(W, H)) as rec:
        for f in src:
            rec.write(f)

    async def read():
        async with RecordedVideoSource(path) as s:
            return [(f.index, f.stamp_s) async for f in s]

    assert asyncio.run(read()) == [(f.index, f.stamp_s) for f in src]


def test_recorder_flushes_sidecar_per_frame_and_checks_input(tmp_path):
    path = tmp_path / "cut.avi"
    rec = VideoRecorder(path, fps=30.0, size=(W, H))
    frames = frames_list(3)
    rec.write(frames[0])
    rec.write(frames[1])
    lines = sidecar_path(path).read_text().splitlines()  # before close: a cut run keeps its stamps
    assert [json.loads(x)["index"] for x in lines] == [0, 1]
    with pytest.raises(ValueError, match="does not follow"):
        rec.write(frames[0])
    with pytest.raises(ValueError, match="80x60, the recording is 160x120"):
        rec.write(Frame(np.zeros((60, 80, 3), np.uint8), 9.0, 9))
    rec.close()
    rec.close()
    with pytest.raises(ValueError, match="unsupported extension"):
        VideoRecorder(tmp_path / "x.gif", 30.0, (W, H))
    NoVideoRecorder().write(frames[2])


def test_unclosed_avi_recording_replays(tmp_path):
    """A run killed mid-recording still replays: what reached the file, with its stamps."""
    import shutil

    rng = np.random.default_rng(7)
    path, copy = tmp_path / "live.avi", tmp_path / "cut.avi"
    rec = VideoRecorder(path, fps=30.0, size=(W, H))
    for i in range(60):
        rec.write(Frame(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), 0.5 + i / 30.0, i))
    shutil.copy(path, copy)  # the file as a killed process leaves it
    shutil.copy(sidecar_path(path), sidecar_path(copy))
    rec.close()

    async def read():
        async with RecordedVideoSource(copy) as s:
            return [(f.index, f.stamp_s) async for f in s]

    got = asyncio.run(read())
    assert len(got) >= 40 and got == [(i, 0.5 + i / 30.0) for i in range(len(got))]


def test_recorded_source_errors_name_the_file(tmp_path):
    async def open_(path):
        async with RecordedVideoSource(path):
            pass

    with pytest.raises(VideoSourceError, match="no such video file"):
        asyncio.run(open_(tmp_path / "missing.avi"))
    path = tmp_path / "v.avi"
    with VideoRecorder(path, fps=30.0, size=(W, H)) as rec:
        rec.write(frames_list(1)[0])
    sidecar_path(path).write_text('{"index": 0}\n')
    with pytest.raises(VideoSourceError, match=r"v\.frames\.jsonl.*line 1"):
        asyncio.run(open_(path))


def test_array_source_rejects_bad_frames():
    async def read(source):
        return [f async for f in source]

    with pytest.raises(ValueError, match="frame 1: expected an \\(H, W, 3\\) uint8"):
        asyncio.run(read(ArrayVideoSource([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint8)])))


@pytest.mark.parametrize("cls", [OpenCvVideoSource, MjpegVideoSource])
def test_unreachable_stream_raises_naming_url(cls):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}/video"

    async def open_():
        async with cls(url, open_timeout_s=3.0):
            pass

    with pytest.raises(VideoSourceError, match=f"127.0.0.1:{port}"):
        asyncio.run(open_())


@pytest.mark.parametrize("cls", [OpenCvVideoSource, MjpegVideoSource])
def test_silent_server_times_out_naming_url(cls):
    with socket.socket() as listener:  # accepts connections (kernel backlog), never answers
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        url = f"http://127.0.0.1:{listener.getsockname()[1]}/video"

        async def open_():
            async with cls(url, open_timeout_s=1.0, read_timeout_s=2.0):
                pass

        with pytest.raises(VideoSourceError, match=f"{url}: not opened within 1 s"):
            asyncio.run(open_())


def test_native_source_reads_capture_stamps():
    with MjpegServer(port=0) as server:
        async def read():
            async with MjpegVideoSource(server.url) as s:
                for i in range(50):  # publish until the client has connected and read 3
                    server.publish(frames_list(1)[0].image, stamp_s=1000.0 + i)
                    try:
                        return await asyncio.wait_for(s.__anext__(), 0.1)
                    except asyncio.TimeoutError:
                        continue
        frame = asyncio.run(read())
    assert frame is not None and 1000.0 <= frame.stamp_s < 1050.0 and frame.stamp_s.is_integer()


@pytest.mark.parametrize("fault", ["corrupt", "truncated"])
def test_native_source_drops_and_counts_a_broken_jpeg_and_reads_on(fault):
    """A corrupt or cut JPEG from the camera (sitl/video/video_faults.py, as the real-time fault matrix injects
    them) is dropped and counted, never decoded half-grey and never the end of the stream (it was: one
    such frame ended the flight with a runner error)."""
    from sitl.video.video_faults import FaultyStream, VideoFault

    image = frames_list(1)[0].image
    with MjpegServer(port=0) as server:
        stream = FaultyStream(server)

        async def read():
            got = []
            async with MjpegVideoSource(server.url) as s:
                for i in range(200):
                    broken = VideoFault(fault, 0.0, None) if i % 2 else None  # every other frame broken
                    stream.publish(image, 1000.0 + i, None, broken, 0.0)
                    try:
                        got.append(await asyncio.wait_for(s.__anext__(), 0.05))
                    except asyncio.TimeoutError:
                        continue
                    if len(got) >= 3 and s.frames_bad >= 3:
                        return got, s.frames_bad, s.last_bad
            return got, s.frames_bad, s.last_bad

        got, bad, last = asyncio.run(read())
    assert len(got) >= 3 and bad >= 3, (len(got), bad)
    assert all(f.stamp_s % 2 == 0 and f.image.shape == image.shape for f in got)  # only the whole ones
    assert ("cut short" in last) if fault == "truncated" else last is not None


def test_native_source_waits_for_a_first_frame_beyond_its_read_timeout_and_closes_at_once():
    """A stream that answered but serves no frame yet (a camera still starting): the reader waits for its
    first frame (first_frame_timeout_s; the runner's take-off wait decides before), and close() wakes it."""
    import time

    with MjpegServer(port=0) as server:  # started, nothing published
        async def wait():
            s = MjpegVideoSource(server.url, read_timeout_s=0.5)
            await s.open()
            with pytest.raises(asyncio.TimeoutError):
                await asyncio.wait_for(s.__anext__(), 1.5)
            t0 = time.monotonic()
            await s.close()
            return time.monotonic() - t0

        assert asyncio.run(wait()) < 1.0


def test_jpeg_problem_tells_a_cut_or_foreign_part_from_a_whole_jpeg():
    from app.video.video_mjpeg import jpeg_problem

    ok, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    jpeg = jpeg.tobytes()
    assert jpeg_problem(jpeg) is None and jpeg_problem(jpeg + b"\r\n") is None
    assert "cut short" in jpeg_problem(jpeg[:-10]) and "SOI" in jpeg_problem(b"GIF89a" + jpeg)
