"""Truth providers for ``perception.oracle.OraclePerception`` (app may import sitl; perception may not).

- ``SimWorldTruth(world)``: lockstep. Remembers the true camera pose of every
  frame it sees (``poll_frames()`` passes the world's frames through), and
  renders that frame's labels and keypoints on demand at that pose.
- ``StreamTruth(url)``: real time. Reads the simulator's truth stream
  (``sitl.render.truth_stream``, ``mavinspect sim serve --truth``) in a thread and
  answers by the video stream's frame index.
"""

from __future__ import annotations

import collections
import socket
import threading
import urllib.parse

from perception.oracle import GroundTruth
from sitl.render.truth_stream import decode_truth, render_truth

KEEP_FRAMES = 64


class SimWorldTruth:
    """Ground truth of a ``SimWorld``'s camera frames, rendered at each frame's true pose."""

    def __init__(self, world, keep: int = KEEP_FRAMES):
        self.world = world
        self._poses: collections.OrderedDict[int, object] = collections.OrderedDict()
        self._keep = keep

    def observe(self, frames) -> None:
        """Remember the true pose of each ``sitl.physics.world.CameraFrame`` (the newest ``keep``)."""
        for f in frames:
            self._poses[f.index] = f.T_world_cam
            while len(self._poses) > self._keep:
                self._poses.popitem(last=False)

    def poll_frames(self):
        """``world.poll_frames()``, remembering their poses."""
        frames = self.world.poll_frames()
        self.observe(frames)
        return frames

    def truth(self, frame_index: int, stamp_s: float) -> GroundTruth | None:
        T = self._poses.get(frame_index)
        if T is None:
            return None
        labels, uv, visible = render_truth(self.world, T)
        return GroundTruth(labels, uv, visible)


class StreamTruth:
    """Client of the simulator's ``/truth`` stream; ``truth()`` waits up to ``wait_s`` for its frame."""

    def __init__(self, url: str, rate_hz: float | None = None, keep: int = KEEP_FRAMES,
                 wait_s: float = 0.25, connect_timeout_s: float = 3.0):
        u = urllib.parse.urlsplit(url)
        if u.scheme != "http" or not u.hostname or not u.port:
            raise ValueError(f"truth stream url must be http://HOST:PORT/truth, got {url!r}")
        self.url, self.wait_s = url, wait_s
        path = u.path or "/truth"
        self._request = path + (f"?rate_hz={rate_hz:g}" if rate_hz else "")
        self._address, self._connect_timeout_s = (u.hostname, u.port), connect_timeout_s
        self._frames: collections.OrderedDict[int, tuple] = collections.OrderedDict()  # (stamp_s, truth, T)
        self._keep = keep
        self._cond = threading.Condition()
        self._closed = False
        self.error: BaseException | None = None
        self._newest = -1
        self._open()
        self._thread = threading.Thread(target=self._run, name="truth-client", daemon=True)
        self._thread.start()

    def _open(self) -> None:
        try:
            self._sock = socket.create_connection(self._address, timeout=self._connect_timeout_s)
            self._sock.sendall(f"GET {self._request} HTTP/1.0\r\nHost: {self._address[0]}\r\n\r\n".encode("ascii"))
            self._fp = self._sock.makefile("rb")
            status = self._fp.readline().decode("latin-1").split(None, 2)
        except OSError as exc:
            raise ConnectionError(f"truth stream {self.url}: {exc}") from exc
        if len(status) < 2 or status[1] != "200":
            self._sock.close()
            raise ConnectionError(f"truth stream {self.url}: HTTP answer {' '.join(status).strip()!r}")
        while self._fp.readline().strip():  # the response headers
            pass
        self._sock.settimeout(None)

    def _run(self) -> None:
        try:
            while not self._closed:
                part = _read_part(self._fp)
                if part is None:
                    break
                index, stamp_s, labels, uv, visible, T = decode_truth(*part)
                with self._cond:
                    self._frames[index] = (stamp_s, GroundTruth(labels, uv, visible), T)
                    self._newest = max(self._newest, index)
                    while len(self._frames) > self._keep:
                        self._frames.popitem(last=False)
                    self._cond.notify_all()
        except (OSError, ValueError) as exc:
            if not self._closed:
                self.error = exc
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()

    def truth(self, frame_index: int, stamp_s: float) -> GroundTruth | None:
        """The truth of video frame ``frame_index``; None if it does not come within ``wait_s``
        (the server renders truth at most at the asked rate, so not every frame has one)."""
        with self._cond:
            self._cond.wait_for(lambda: self._closed or frame_index in self._frames
                                or self._newest > frame_index, self.wait_s)
            hit = self._frames.get(frame_index)
        return None if hit is None else hit[1]

    def T_world_cam(self, frame_index: int):
        """The true camera pose (4x4, NED, optical) the simulator sent with that frame, or None."""
        with self._cond:
            hit = self._frames.get(frame_index)
        return None if hit is None else hit[2]

    def received(self) -> list[tuple[int, float]]:
        """(frame index, capture stamp_s) of the truth frames kept, oldest first."""
        with self._cond:
            return [(i, v[0]) for i, v in self._frames.items()]

    def close(self) -> None:
        self._closed = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)  # wakes the reader thread
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        self._fp.close()
        self._sock.close()

    def __enter__(self) -> "StreamTruth":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_part(fp) -> tuple[dict[str, str], bytes] | None:
    """The next (headers, body) of a multipart stream; None at its end."""
    line = b""
    while not line.startswith(b"--"):
        line = fp.readline()
        if not line:
            return None
        line = line.strip()
    headers: dict[str, str] = {}
    while True:
        line = fp.readline()
        if not line:
            return None
        line = line.strip()
        if not line:
            break
        name, _, value = line.decode("ascii").partition(":")
        headers[name.strip().lower()] = value.strip()
    body = fp.read(int(headers["content-length"]))
    return headers, body
