"""The simulator's MJPEG stream (or any ``multipart/x-mixed-replace`` JPEG stream) read natively.

:class:`MjpegVideoSource` is a :class:`app.video.video.VideoSource` that keeps each frame's capture stamp
(the ``X-Timestamp`` part header), which ``cv2.VideoCapture`` would lose.
"""

from __future__ import annotations

import http.client
import socket
import time
import urllib.parse
from typing import Callable

import cv2
import numpy as np

from app.video.video import VideoSourceError, _ThreadedSource


class MjpegVideoSource(_ThreadedSource):
    """An MJPEG-over-HTTP stream read natively, keeping each part's ``X-Timestamp``
    (and ``X-Frame-Index``, so frames the server dropped show as index gaps).

    Parts without the headers are stamped at receipt on ``clock`` and counted here. Works with
    any ``multipart/x-mixed-replace`` JPEG stream (IP cameras, mjpg-streamer).

    A part that is no whole JPEG (no SOI at its start or no EOI at its end: cut short; or one no
    decoder reads: corrupt) is dropped and counted (``frames_bad``, ``last_bad``), never decoded into
    a half-grey picture and never the end of the stream: one bad frame from a camera must not end a
    flight, and a stream of them is a stream without frames (the mission's frame gap).
    """

    name = "mjpeg"

    def __init__(self, url: str, *, realtime: bool = True, open_timeout_s: float = 5.0,
                 read_timeout_s: float = 5.0, first_frame_timeout_s: float = 120.0,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__(url, realtime, open_timeout_s)
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise VideoSourceError(url, "expected an http://host:port/path URL")
        self._parts = parts
        self.read_timeout_s = float(read_timeout_s)
        # A stream that answered but serves no frame yet (a camera still starting) is waited for this
        # long; the runner's take-off wait (RunnerConfig.takeoff_wait_s) is what decides before that.
        self.first_frame_timeout_s = float(first_frame_timeout_s)
        self._clock = clock

    async def close(self) -> None:
        """Shut the connection (a reader waiting for a first frame wakes at once), then as every source."""
        sock = getattr(self, "_sock", None)
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        await super().close()

    def _run(self, opened) -> None:
        p = self._parts
        # One socket timeout for connect and reads; open() enforces open_timeout_s on its own.
        conn = http.client.HTTPConnection(p.hostname, p.port or 80, timeout=self.read_timeout_s)
        try:
            try:
                conn.request("GET", (p.path or "/") + (f"?{p.query}" if p.query else ""))
                self._sock = conn.sock  # getresponse() lets go of it for a closing (HTTP/1.0) response
                resp = conn.getresponse()
            except OSError as exc:
                raise VideoSourceError(self.url, f"cannot connect: {exc}") from None
            ctype = resp.getheader("Content-Type", "")
            if resp.status != 200 or "multipart" not in ctype:
                raise VideoSourceError(self.url, f"HTTP {resp.status}, Content-Type {ctype!r}: "
                                                 "not an MJPEG stream")
            opened()
            self._sock.settimeout(self.first_frame_timeout_s)
            while not self._stop.is_set():
                part = _read_part(resp)
                if part is None:
                    return  # the server closed the stream
                self._sock.settimeout(self.read_timeout_s)
                headers, body = part
                problem = jpeg_problem(body)
                bgr = None if problem else cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
                if bgr is None:
                    self.frames_bad += 1
                    self.last_bad = (f"part {self.frames_read + self.frames_bad - 1}: "
                                     f"{problem or 'does not decode'} ({len(body)} bytes)")
                    continue
                stamp, index = headers.get("x-timestamp"), headers.get("x-frame-index")
                stamp_s = float(stamp) if stamp is not None else self._clock()
                if not self._emit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp_s,
                                  int(index) if index is not None else None):
                    return
        finally:
            conn.close()


def jpeg_problem(body: bytes) -> str | None:
    """Why ``body`` is no whole JPEG (None when it looks like one): it must start with SOI (FF D8) and end
    with EOI (FF D9), trailing padding aside. libjpeg decodes a cut JPEG into a half-grey picture with a
    warning only; this is how a cut one is told apart."""
    if body[:2] != b"\xff\xd8":
        return "no JPEG start (SOI)"
    if body.rstrip(b"\r\n\x00")[-2:] != b"\xff\xd9":
        return "cut short (no JPEG end, EOI)"
    return None


def _read_part(resp) -> tuple[dict[str, str], bytes] | None:
    """Next ``(headers, body)`` of a multipart stream; None at its end. Needs Content-Length."""
    line = resp.readline()
    while line in (b"\r\n", b"\n"):
        line = resp.readline()
    if not line:
        return None
    if not line.startswith(b"--"):
        raise ValueError(f"expected a multipart boundary, got {line[:40]!r}")
    headers: dict[str, str] = {}
    while (line := resp.readline()) not in (b"\r\n", b"\n", b""):
        key, _, value = line.decode("latin-1").partition(":")
        headers[key.strip().lower()] = value.strip()
    if "content-length" not in headers:
        if not line:
            return None  # the stream ended inside the part's headers
        raise ValueError("multipart part without Content-Length")
    body = resp.read(int(headers["content-length"]))
    return (headers, body) if len(body) == int(headers["content-length"]) else None
