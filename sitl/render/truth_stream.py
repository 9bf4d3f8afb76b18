"""Ground truth of the published camera frames, served over HTTP for the oracle perception.

Per published frame, the true instance-label image (PNG, lossless) and the
keypoints (JSON: frame index, stamp, pixels, visibility), rendered at that
frame's true camera pose. Wire format (``multipart/x-mixed-replace``, as the
MJPEG stream of ``sitl.video.video_server``; one part per frame)::

    --mavinspecttruth
    Content-Type: image/png
    Content-Length: 2345
    X-Frame-Index: 370              (the video stream's X-Frame-Index of the same frame)
    X-Timestamp: 12.345678          (capture time, simulation seconds)
    X-Truth: {"index": 370, "stamp_s": 12.345678, "uv": [[u, v] | null, ...], "visible": [true, ...],
              "T_world_cam": [[...4x4...]]}

    <PNG bytes of the (H, W) uint8 instance labels>

Rendering labels costs ~10 ms a frame, so the simulator renders them only
while a client is connected, and at most at the rate the clients ask for
(``GET /truth?rate_hz=10``; no rate: every published frame). The client is
``app.sim.oracle_truth.StreamTruth``.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import urllib.parse
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

from sitl.render.render import project_keypoints

BOUNDARY = "mavinspecttruth"
TRUTH_PATH = "/truth"
CLIENT_SEND_TIMEOUT_S = 2.0


@dataclass(frozen=True, eq=False)
class TruthFrame:
    """One frame's truth, encoded once for every client."""

    index: int
    stamp_s: float
    png: bytes
    keypoints_json: str


def render_truth(world, T_world_cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(labels (H, W) uint8, uv (K, 2), visible (K,)) of ``world``'s car seen from ``T_world_cam``.

    The car is static, so a render made after the frame's capture at the frame's
    pose is that frame's truth (the drone's own geoms are not rendered).
    """
    r = world.renderer.render(world.data, T_world_cam, what=("labels", "depth"))
    uv, visible = project_keypoints(world.scene, T_world_cam, depth=r.depth)
    return r.labels, uv, visible


def encode_truth(index: int, stamp_s: float, labels, uv, visible, T_world_cam=None) -> TruthFrame:
    """One frame's truth; ``T_world_cam`` (a ``Pose``), when given, travels as a 4x4 list for scoring."""
    ok, png = cv2.imencode(".png", np.ascontiguousarray(labels, dtype=np.uint8))
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode the label PNG")
    uv_list = [None if not np.all(np.isfinite(p)) else [round(float(p[0]), 3), round(float(p[1]), 3)]
               for p in np.asarray(uv, float)]
    doc = {"index": int(index), "stamp_s": round(float(stamp_s), 6), "uv": uv_list,
           "visible": [bool(v) for v in visible]}
    if T_world_cam is not None:
        doc["T_world_cam"] = np.round(T_world_cam.as_matrix(), 9).tolist()
    return TruthFrame(int(index), float(stamp_s), png.tobytes(), json.dumps(doc, separators=(",", ":")))


def multipart_part(frame: TruthFrame) -> bytes:
    head = (f"--{BOUNDARY}\r\nContent-Type: image/png\r\nContent-Length: {len(frame.png)}\r\n"
            f"X-Frame-Index: {frame.index}\r\nX-Timestamp: {frame.stamp_s:.6f}\r\n"
            f"X-Truth: {frame.keypoints_json}\r\n\r\n")
    return head.encode("ascii") + frame.png + b"\r\n"


def decode_truth(headers: dict[str, str], body: bytes):
    """(index, stamp_s, labels, uv, visible, T_world_cam 4x4 or None) of one part (header names lower-case)."""
    doc = json.loads(headers["x-truth"])
    labels = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2:
        raise ValueError(f"truth frame {doc.get('index')}: the label PNG does not decode to one channel")
    uv = np.array([[math.nan, math.nan] if p is None else p for p in doc["uv"]], float).reshape(-1, 2)
    T = np.array(doc["T_world_cam"], float) if "T_world_cam" in doc else None
    return int(doc["index"]), float(doc["stamp_s"]), labels, uv, np.array(doc["visible"], bool), T


class _Board:
    def __init__(self):
        self.cond = threading.Condition()
        self.frame: TruthFrame | None = None
        self.closed = False

    def put(self, frame: TruthFrame) -> None:
        with self.cond:
            self.frame = frame
            self.cond.notify_all()

    def wait_newer(self, last: int, timeout_s: float) -> TruthFrame | None:
        with self.cond:
            self.cond.wait_for(lambda: self.closed or (self.frame is not None and self.frame.index > last), timeout_s)
            f = self.frame
            return None if self.closed or f is None or f.index <= last else f


class _Handler(BaseHTTPRequestHandler):
    server: "_Server"
    protocol_version = "HTTP/1.0"

    def do_GET(self):  # noqa: N802 (http.server's name)
        url = urllib.parse.urlsplit(self.path)
        if url.path != TRUTH_PATH:
            self.send_error(404, f"no such stream; try {TRUTH_PATH}")
            return
        try:
            rate = float(urllib.parse.parse_qs(url.query).get("rate_hz", ["inf"])[0])
            if not rate > 0:
                raise ValueError
        except ValueError:
            self.send_error(400, "rate_hz must be a positive number")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.end_headers()
        owner = self.server.owner
        owner._add_client(self.connection, rate)
        try:
            self.connection.settimeout(CLIENT_SEND_TIMEOUT_S)
            last = -1
            while not owner._board.closed:
                frame = owner._board.wait_newer(last, 0.5)
                if frame is not None:
                    last = frame.index
                    self.wfile.write(multipart_part(frame))
                    self.wfile.flush()
        except (OSError, ValueError):
            pass
        finally:
            owner._remove_client(self.connection)

    def log_message(self, format, *args):  # noqa: A002
        pass


class _Server(ThreadingHTTPServer):
    daemon_threads = False
    block_on_close = True

    def __init__(self, address, owner: "TruthServer"):
        self.owner = owner
        super().__init__(address, _Handler)


class TruthServer:
    """Serves truth frames at ``/truth``; ``wants(stamp_s)`` tells the simulator whether to render one."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.host, self._port = host, int(port)
        self._board = _Board()
        self._clients: dict[socket.socket, float] = {}  # connection -> asked rate_hz
        self._lock = threading.Lock()
        self._httpd: _Server | None = None
        self._thread: threading.Thread | None = None
        self._last_stamp_s = -math.inf
        self.published = 0

    def start(self) -> "TruthServer":
        try:
            self._httpd = _Server((self.host, self._port), self)
        except OSError as exc:
            raise OSError(exc.errno, f"truth server cannot bind {self.host}:{self._port}: {exc.strerror}") from None
        self._port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"truth-server:{self._port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        with self._board.cond:
            self._board.closed = True
            self._board.cond.notify_all()
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        httpd.shutdown()
        with self._lock:
            for conn in self._clients:
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        httpd.server_close()
        self._thread.join()

    def __enter__(self) -> "TruthServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("", "0.0.0.0") else self.host
        return f"http://{host}:{self._port}{TRUTH_PATH}"

    @property
    def client_count(self) -> int:
        with self._lock:
            return len(self._clients)

    def wants(self, stamp_s: float) -> bool:
        """A client is connected and the fastest one's period has passed since the last truth frame."""
        with self._lock:
            if not self._clients:
                return False
            rate = max(self._clients.values())
        return stamp_s - self._last_stamp_s >= 1.0 / rate - 1e-9

    def publish(self, index: int, stamp_s: float, labels, uv, visible, T_world_cam=None) -> TruthFrame:
        frame = encode_truth(index, stamp_s, labels, uv, visible, T_world_cam)
        self._last_stamp_s = float(stamp_s)
        self.published += 1
        self._board.put(frame)
        return frame

    def _add_client(self, conn, rate_hz: float) -> None:
        with self._lock:
            self._clients[conn] = rate_hz

    def _remove_client(self, conn) -> None:
        with self._lock:
            self._clients.pop(conn, None)
