"""The MJPEG server (sitl/video/video_server.py) and the stream-latency tools (sitl/video/video_latency.py).

The server: binding and its URL, a port in use, the multipart wire format with the capture stamp,
a slow client that drops frames without blocking the publisher or the other clients. The tools: the
frame counter drawn into an image survives JPEG, and the latency measurement reads its frames in order.
The app's readers of the stream are tests/integration/test_video.py's.
"""

from __future__ import annotations

import asyncio
import socket
import threading

import cv2
import numpy as np
import pytest

from app.video.video import OpenCvVideoSource
from app.video.video_mjpeg import MjpegVideoSource
from sitl.video.video_latency import draw_counter, measure_stream_latency, read_counter
from sitl.video.video_server import MjpegServer, PortInUseError
from video_frames import frames_list


def test_server_binds_reports_url_and_port_in_use():
    with MjpegServer(port=0) as a:
        assert a.port > 0 and a.url == f"http://127.0.0.1:{a.port}/video"
        with pytest.raises(PortInUseError, match=f"127.0.0.1:{a.port}"):
            MjpegServer(port=a.port).start()
        with pytest.raises(ValueError, match="RGB"):
            a.publish(np.zeros((10, 10), np.uint8), 0.0)
    a.stop()  # idempotent


def _http_get(port: int, path: str) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(f"GET {path} HTTP/1.0\r\n\r\n".encode())
    return s


def _read_until(s: socket.socket, marker: bytes, buf: bytes = b"", limit: int = 1 << 22) -> bytes:
    while marker not in buf and len(buf) < limit:
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    return buf


def test_server_serves_multipart_with_stamp_header_and_404():
    with MjpegServer(port=0) as server:
        with _http_get(server.port, "/nothing") as s:
            assert b" 404 " in _read_until(s, b"\r\n")
        with _http_get(server.port, "/") as s:
            head = _read_until(s, b"\r\n\r\n")
            assert b"multipart/x-mixed-replace; boundary=" in head
            server.publish(frames_list(1)[0].image, stamp_s=12.5)
            part = _read_until(s, b"X-Frame-Index: 0\r\n", buf=head)
            assert b"Content-Type: image/jpeg\r\n" in part and b"X-Timestamp: 12.500000\r\n" in part
    assert server.client_stats()[-1].frames_sent == 1


def test_slow_client_drops_frames_without_blocking_publisher_or_others():
    rng = np.random.default_rng(3)
    big = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)  # ~250 kB JPEGs fill buffers
    with MjpegServer(port=0, jpeg_quality=95) as server:
        slow = _http_get(server.port, "/video")
        slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        fast_counters: list[int] = []

        async def fast_reader(n):
            async with MjpegVideoSource(server.url) as s:
                async for f in s:
                    fast_counters.append(read_counter(f.image))
                    if len(fast_counters) >= n:
                        return

        def publish_all():
            while len(server.client_stats()) < 2:
                threading.Event().wait(0.01)
            for i in range(150):
                server.publish(draw_counter(big.copy(), i), i / 30.0)
                threading.Event().wait(0.005)

        pub = threading.Thread(target=publish_all, daemon=True)
        pub.start()
        asyncio.run(asyncio.wait_for(fast_reader(20), timeout=30))
        pub.join(30)
        assert not pub.is_alive(), "publish() blocked on a client that reads nothing"
        slow_stats = server.client_stats()[0]
        assert slow_stats.frames_dropped > 0 and slow_stats.frames_sent < 150
        assert fast_counters == sorted(set(fast_counters))
        slow.close()


def test_counter_pattern_round_trips_through_jpeg():
    rng = np.random.default_rng(5)
    for value in (0, 1, 0xBEEF, 2 ** 16 - 1):
        img = draw_counter(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), value)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 60])
        assert read_counter(cv2.imdecode(buf, cv2.IMREAD_COLOR)) == value
    assert read_counter(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)) is None


def test_measure_stream_latency_gets_frames_in_order():
    result = measure_stream_latency(seconds=1.0, width_px=320, height_px=240, source_factory=OpenCvVideoSource)
    assert result["frames_received"] >= 5 and result["in_order"]
    assert 0.0 < result["median_ms"] <= result["p90_ms"] <= result["max_ms"]
