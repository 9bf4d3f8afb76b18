"""The simulated camera as a network video stream: MJPEG over HTTP.

The wire format is the one IP cameras and ``mjpg-streamer`` serve and that
OpenCV/FFmpeg (``mpjpeg`` demuxer), browsers, VLC and QGroundControl read::

    HTTP/1.0 200 OK
    Content-Type: multipart/x-mixed-replace; boundary=mavinspectframe

    --mavinspectframe
    Content-Type: image/jpeg
    Content-Length: 12345
    X-Timestamp: 12.345678        (capture time, simulation seconds)
    X-Frame-Index: 370

    <JPEG bytes>

Each frame is JPEG-encoded once, in :meth:`MjpegServer.publish`, on the
publisher's thread; every client thread then sends the newest frame it has
not sent yet. A slow client skips frames (counted as dropped) and never
slows the publisher or the other clients: the newest frame wins.
"""

from __future__ import annotations

import errno
import socket
import threading
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

BOUNDARY = "mavinspectframe"
VIDEO_PATHS = ("/video", "/")
# A client that accepts no bytes for this long is disconnected (its thread must end on stop()).
CLIENT_SEND_TIMEOUT_S = 2.0


class PortInUseError(OSError):
    """The video server's address is taken by another process (or another server)."""

    def __init__(self, host: str, port: int):
        super().__init__(errno.EADDRINUSE, f"video server cannot bind {host}:{port}: address in use")
        self.host = host
        self.port = port


@dataclass(frozen=True)
class EncodedFrame:
    """One published frame, JPEG-encoded once for every client."""

    jpeg: bytes
    stamp_s: float
    index: int  # 0, 1, 2, ... in publish order


@dataclass(frozen=True)
class ClientStats:
    """What one client connection got: frames sent, and frames it was too slow for."""

    address: str
    frames_sent: int
    frames_dropped: int
    connected: bool


def multipart_part(frame: EncodedFrame) -> bytes:
    """One part of the ``multipart/x-mixed-replace`` body (boundary line, headers, JPEG)."""
    head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(frame.jpeg)}\r\n"
            f"X-Timestamp: {frame.stamp_s:.6f}\r\nX-Frame-Index: {frame.index}\r\n\r\n")
    return head.encode("ascii") + frame.jpeg + b"\r\n"


class _FrameBoard:
    """The newest frame and a condition to wait for a newer one (thread-safe)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame: EncodedFrame | None = None
        self._closed = False

    def put(self, frame: EncodedFrame) -> None:
        with self._cond:
            self._frame = frame
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def wait_newer(self, last_index: int, timeout_s: float) -> EncodedFrame | None:
        """The newest frame with index > ``last_index``; None when closed or on timeout."""
        with self._cond:
            self._cond.wait_for(lambda: self._closed or (
                self._frame is not None and self._frame.index > last_index), timeout_s)
            if self._closed or self._frame is None or self._frame.index <= last_index:
                return None
            return self._frame

    @property
    def closed(self) -> bool:
        return self._closed


class _Client:
    """Counters of one connection (written by its thread, read by anyone)."""

    def __init__(self, address: str, conn: socket.socket):
        self.address = address
        self.conn = conn
        self.sent = 0
        self.dropped = 0
        self.last_index = -1
        self.connected = True

    def stats(self, newest_index: int) -> ClientStats:
        """Frames between the last one sent and the newest will never be sent: dropped too."""
        behind = max(0, newest_index - self.last_index - 1) if self.last_index >= 0 else 0
        return ClientStats(self.address, self.sent, self.dropped + behind, self.connected)


class _Handler(BaseHTTPRequestHandler):
    server: "_HttpServer"
    protocol_version = "HTTP/1.0"

    def do_GET(self):  # noqa: N802 (http.server's name)
        if self.path.split("?", 1)[0] not in VIDEO_PATHS:
            self.send_error(404, f"no such stream; try {VIDEO_PATHS[0]}")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Pragma", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        client = self.server.owner._register(self.client_address, self.connection)
        try:
            self._stream(client)
        except (OSError, ValueError):  # client went away, send timed out, or socket shut down
            pass
        finally:
            client.connected = False

    def _stream(self, client: _Client) -> None:
        board = self.server.owner._board
        self.connection.settimeout(CLIENT_SEND_TIMEOUT_S)
        last = -1
        while not board.closed:
            frame = board.wait_newer(last, timeout_s=0.5)
            if frame is None:
                continue
            if last >= 0:
                client.dropped += frame.index - last - 1
            client.last_index = last = frame.index  # with dropped, before the (maybe slow) write
            self.wfile.write(multipart_part(frame))
            self.wfile.flush()
            client.sent += 1

    def log_message(self, format, *args):  # noqa: A002 (http.server's signature)
        pass  # one line per request on stderr is noise for a video stream


class _HttpServer(ThreadingHTTPServer):
    daemon_threads = False  # server_close() joins the client threads
    block_on_close = True

    def __init__(self, address, owner: "MjpegServer"):
        self.owner = owner
        super().__init__(address, _Handler)


class MjpegServer:
    """Serve published RGB frames as MJPEG over HTTP at ``/video`` (and ``/``).

    ``start()`` binds (port 0 picks a free port; see :attr:`url`), ``publish()``
    hands over a frame from the simulator's thread without waiting for any
    client, ``stop()`` closes every connection and joins every thread.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8554, jpeg_quality: int = 85):
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"video server port must be in 0..65535, got {port!r}")
        if not 0 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 0..100, got {jpeg_quality!r}")
        self.host = host
        self._port = int(port)
        self.jpeg_quality = int(jpeg_quality)
        self._board = _FrameBoard()
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._httpd: _HttpServer | None = None
        self._thread: threading.Thread | None = None
        self._published = 0

    @classmethod
    def from_config(cls, video) -> "MjpegServer":
        """From a :class:`config.VideoConfig`."""
        return cls(video.host, video.port, video.jpeg_quality)

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> "MjpegServer":
        if self._httpd is not None:
            raise RuntimeError("MjpegServer already started")
        if self._board.closed:
            raise RuntimeError("MjpegServer was stopped; make a new one")
        try:
            self._httpd = _HttpServer((self.host, self._port), self)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(self.host, self._port) from None
            raise OSError(exc.errno, f"video server cannot bind {self.host}:{self._port}: "
                                     f"{exc.strerror}") from None
        self._port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"mjpeg-server:{self._port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Close every client and the listening socket; join all threads. Idempotent."""
        self._board.close()
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        httpd.shutdown()
        with self._lock:
            for c in self._clients:
                _shutdown_socket(c.conn)
        httpd.server_close()  # joins the client threads (block_on_close)
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def __enter__(self) -> "MjpegServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- frames ------------------------------------------------------------------------------

    def publish(self, rgb: np.ndarray, stamp_s: float) -> EncodedFrame:
        """Encode an (H, W, 3) uint8 RGB image once and make it every client's next frame."""
        return self.publish_jpeg(self.encode(rgb), stamp_s)

    def encode(self, rgb: np.ndarray) -> bytes:
        """The JPEG of an (H, W, 3) uint8 RGB image at this server's quality."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"publish expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError("cv2.imencode failed to encode a JPEG frame")
        return buf.tobytes()

    def publish_jpeg(self, jpeg: bytes, stamp_s: float) -> EncodedFrame:
        """Make these bytes (a JPEG, or what a faulty camera sends instead) every client's next frame."""
        frame = EncodedFrame(bytes(jpeg), float(stamp_s), self._published)
        self._published += 1
        self._board.put(frame)
        return frame

    # --- introspection -----------------------------------------------------------------------

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        return f"http://{self._url_host()}:{self._port}{VIDEO_PATHS[0]}"

    @property
    def frames_published(self) -> int:
        return self._published

    def client_stats(self) -> list[ClientStats]:
        """One entry per connection since start, in connection order."""
        with self._lock:
            return [c.stats(self._published - 1) for c in self._clients]

    def _register(self, address, conn: socket.socket) -> _Client:
        client = _Client(f"{address[0]}:{address[1]}", conn)
        with self._lock:
            self._clients.append(client)
        return client

    def _url_host(self) -> str:
        return "127.0.0.1" if self.host in ("", "0.0.0.0") else self.host


def _shutdown_socket(conn: socket.socket) -> None:
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
