"""Perception in a separate process, so inference never blocks the asyncio loop (docs/design.md "Data flow").

``PerceptionWorker(factory, realtime=True)`` spawns one child process (the
``spawn`` start method: no forked copy of the parent's threads, MAVSDK or
MuJoCo). The child lowers its own CPU priority with ``os.nice`` so the
simulator and the control loop keep real time, builds its perception with
``factory()`` (a picklable zero-argument callable, e.g. a ``functools.partial``
of a module-level function) and answers one frame at a time.

- Real time: the newest frame wins. While the child works on a frame, newer
  frames replace the one waiting (each replaced frame is counted in
  ``frames_dropped``); the child never sees a stale backlog.
- Lockstep (``realtime=False``): every frame is processed, in order.

Each :class:`WorkerResult` carries the frame's index and capture stamp (the
``Detections`` keep the source's ``stamp_s``, not the time of inference), the
inference time measured in the child, and when the parent got it. One parent
thread talks to the child over a pipe; results reach the event loop through
``loop.call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import multiprocessing as mp
import os
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Callable

from perception.types import Detections

log = logging.getLogger(__name__)

WORKER_NICE = 10  # added to the child's niceness (0 = normal priority, 19 = lowest)
START_TIMEOUT_S = 60.0  # the child imports numpy/cv2/torch and builds its model


class PerceptionUnavailable(RuntimeError):
    """The perception could not be built (missing weights, truth stream down...); the message says why."""


@dataclass(frozen=True, eq=False)
class WorkerResult:
    detections: Detections | None  # None when processing this frame failed (see ``error``)
    frame_index: int
    stamp_s: float  # capture stamp of the frame, on the video source's clock
    infer_ms: float  # time the child spent on it
    received_s: float  # time.monotonic() when the parent had the result
    error: str | None = None


def _child_main(conn, factory: Callable[[], object], nice: int) -> None:
    """The child: lower priority, build the perception, then answer frames until told to stop."""
    try:
        if nice:
            os.nice(nice)
    except OSError:
        pass
    try:
        perception = factory()
    except Exception as exc:  # reported to the parent as a clear error
        conn.send(("unavailable", f"{type(exc).__name__}: {exc}" if not isinstance(exc, PerceptionUnavailable)
                   else str(exc)))
        return
    conn.send(("ready", None))
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            image, stamp_s, index = msg
            t0 = time.perf_counter()
            try:
                det = perception.process(image, stamp_s, index)
                conn.send(("result", (det, index, stamp_s, 1e3 * (time.perf_counter() - t0), None)))
            except Exception as exc:
                conn.send(("result", (None, index, stamp_s, 1e3 * (time.perf_counter() - t0),
                                      "".join(traceback.format_exception_only(exc)).strip())))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        try:
            perception.close()
        except Exception:
            pass


class PerceptionWorker:
    """One perception child process; ``submit`` frames, ``await get()`` results (see module docstring)."""

    def __init__(self, factory: Callable[[], object], realtime: bool = True, nice: int = WORKER_NICE,
                 start_timeout_s: float = START_TIMEOUT_S):
        self.factory, self.realtime, self.nice = factory, realtime, nice
        self.start_timeout_s = start_timeout_s
        self.frames_submitted = self.frames_dropped = self.frames_done = self.frames_failed = 0
        self._pending: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self._proc = self._conn = self._thread = None
        self._results: asyncio.Queue[WorkerResult] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.error: str | None = None
        self.busy_since_s: float | None = None  # time.monotonic() when the frame now in the child was sent

    async def start(self) -> None:
        """Spawn the child and wait until its perception is built; ``PerceptionUnavailable`` if not."""
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_child_main, args=(child, self.factory, self.nice),
                                 name="mavinspect-perception", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        self._loop = asyncio.get_running_loop()
        self._results = asyncio.Queue()
        kind, detail = await asyncio.to_thread(self._await_ready)
        if kind != "ready":
            await self.close()
            raise PerceptionUnavailable(detail)
        self._thread = threading.Thread(target=self._pump, name="perception-pump", daemon=True)
        self._thread.start()

    def _await_ready(self) -> tuple[str, str | None]:
        if not self._conn.poll(self.start_timeout_s):
            return "unavailable", f"the perception worker did not start within {self.start_timeout_s:g} s"
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            return "unavailable", f"the perception worker died while starting (exit code {self._proc.exitcode})"

    def submit(self, image, stamp_s: float, frame_index: int) -> None:
        """Queue a frame; in real time it replaces (and drops) a frame still waiting."""
        with self._cond:
            if self._closing:
                return
            if self.realtime and self._pending:
                self.frames_dropped += len(self._pending)
                self._pending.clear()
            self._pending.append((image, float(stamp_s), int(frame_index)))
            self.frames_submitted += 1
            self._cond.notify()

    @property
    def pid(self) -> int | None:
        """The child's process id (None before start)."""
        return None if self._proc is None else self._proc.pid

    async def get(self) -> WorkerResult:
        """The next result (raises ``PerceptionUnavailable`` once the child has died)."""
        result = await self._results.get()
        if result is None:
            raise PerceptionUnavailable(self.error or "the perception worker stopped")
        return result

    def _pump(self) -> None:
        """Parent thread: send the waiting frame, wait for its result, hand it to the loop."""
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._closing or self._pending)
                if self._closing:
                    return
                frame = self._pending.popleft()
            try:
                self.busy_since_s = time.monotonic()
                self._conn.send(frame)
                kind, payload = self._conn.recv()
                self.busy_since_s = None
            except (EOFError, OSError, BrokenPipeError) as exc:
                self.busy_since_s = None
                self._proc.join(1.0)
                self.error = f"the perception worker died ({type(exc).__name__}, exit code {self._proc.exitcode})"
                self._post(None)
                return
            det, index, stamp_s, infer_ms, error = payload
            self.frames_done += 1
            if error:
                self.frames_failed += 1
                log.warning("perception failed on frame %d: %s", index, error)
            self._post(WorkerResult(det, index, stamp_s, infer_ms, time.monotonic(), error))

    def _post(self, result: WorkerResult | None) -> None:
        try:
            self._loop.call_soon_threadsafe(self._results.put_nowait, result)
        except RuntimeError:  # the loop is closed
            pass

    def busy_s(self) -> float | None:
        """How long the child has been on its current frame (None when idle): a hung child shows here."""
        since = self.busy_since_s
        return None if since is None else time.monotonic() - since

    async def close(self) -> None:
        """Stop the child (politely, then terminate, then kill: a stopped or hung child ignores the rest)
        and the pump thread."""
        hung = self.busy_s() is not None and self.busy_s() > 1.0
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if hung and self._proc is not None and self._proc.is_alive():
            self._proc.kill()  # the pump waits on its answer: only its death ends that wait
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5.0)
        if self._conn is not None:
            try:
                self._conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        if self._proc is not None:
            await asyncio.to_thread(self._proc.join, 3.0)
            if self._proc.is_alive():
                self._proc.terminate()
                await asyncio.to_thread(self._proc.join, 2.0)
            if self._proc.is_alive():
                self._proc.kill()
                await asyncio.to_thread(self._proc.join, 2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    async def __aenter__(self) -> "PerceptionWorker":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()


# --- factories (module-level, so they pickle into the spawned child) ---------------------------


def stream_oracle(truth_url: str, noise=None, wait_s: float = 0.25):
    """Oracle perception fed by the simulator's truth stream (``mavinspect sim serve --truth``)."""
    from config.category import car_category
    from perception.oracle import OracleNoise, OraclePerception

    from app.sim.oracle_truth import StreamTruth

    try:
        truth = StreamTruth(truth_url, wait_s=wait_s)
    except ConnectionError as exc:
        raise PerceptionUnavailable(f"oracle perception: {exc}") from exc
    perception = OraclePerception(truth, car_category(), OracleNoise() if noise is None else noise)
    perception.close = truth.close  # closing the oracle closes its stream
    return perception


def cnn_perception(fusion: bool | None = None, config_file: str | None = None):
    """The CNN perception (perception.cnn.CnnPerception with config/perception.yaml or ``config_file``).

    ``fusion`` None keeps the configuration's choice. Missing trained weights or a bad
    configuration raise PerceptionUnavailable with the file and how to make it.
    """
    from perception.cnn import CnnPerception
    from perception.config import load_perception_config
    from perception.models.bundle import MissingWeightsError

    try:
        return CnnPerception(load_perception_config(config_file), fusion=fusion)
    except (MissingWeightsError, ValueError) as exc:  # ValueError: a ConfigError, or weights of another arch
        raise PerceptionUnavailable(f"--perception cnn: {exc}") from None


def check_cnn_weights(config_file: str | None = None) -> None:
    """Fail early, without loading any network: PerceptionUnavailable when a weights file is missing."""
    from config.loader import ConfigError
    from perception.config import load_perception_config
    from perception.models.bundle import MissingWeightsError, check_weights

    try:
        cfg = load_perception_config(config_file)
        check_weights(cfg.weights_path(), cfg.arch)
    except (MissingWeightsError, ConfigError) as exc:
        raise PerceptionUnavailable(f"--perception cnn: {exc}") from None
