"""Pieces of the real-time runner (app/drivers/runner.py), each small enough to test on its own (the pose
history and the setpoint stream, which the lockstep runner uses too, are app/drivers/pose_history.py and
app/drivers/setpoints.py).

- :class:`ClockMap`: a video source's capture stamps on the runner's clock. The offset is the
  smallest ``receipt - stamp`` seen over a sliding window (the frame that travelled fastest
  bounds the true offset best), so the simulator's stamps (simulation seconds) and an
  OpenCV source's receipt stamps (``time.monotonic``) both land on ``time.monotonic``.
- :class:`MissionThread`: calls ``mission.step`` on one daemon thread, so a mission that hangs
  stalls only its own tick task, never the event loop (the streamer and watchdog keep running).
- :class:`FrameRecorderThread`: writes video frames off the event loop (drops, counted, when
  the disk cannot keep up).
- :class:`TelemetryWatch`: what the runner's watcher sees in each telemetry sample (flight-mode
  changes, link loss and regain, low battery; a link silent too long, a stalled mission, the
  time limit), as events and the reason for an emergency.
- :class:`SignalAborts`: SIGINT and SIGTERM as operator aborts while a run flies.
- :class:`DelayLine`: perception results held back by a latency to simulate (the oracle's).
- :class:`TruthMonitor`: the ground truth a simulated run gives the runner (a Protocol).
"""

from __future__ import annotations

import asyncio
import collections
import math
import queue
import signal
import threading
import time
from typing import Callable, Protocol

import numpy as np

from control.types import PoseNed

from app.links.telemetry import LinkFlightMode, VehicleTelemetry


class TruthMonitor(Protocol):
    """Ground truth a simulated run has (app/sim/sim_truth.py builds one from the simulator or `sim follow`)."""

    def score(self, frame_index: int, part: str, area_target_pct: float) -> dict | None: ...

    def pose_and_clearance(self, frame_index: int | None) -> tuple[PoseNed | None, float | None]: ...

    def pop_events(self) -> list[dict]: ...  # simulator events, ``time_s`` in simulation seconds


class ClockMap:
    """Source stamps -> local clock, from each frame's (stamp, receipt) over the last ``window_s``.

    ``offset = receipt - stamp`` is the true offset plus a transport delay that varies from
    frame to frame. The offset also drifts: the simulator's clock falls behind the wall clock
    when the machine is overloaded. So the offsets of the window are detrended by their
    least-squares slope, brought to the newest receipt, and the smallest is taken (the frame
    that travelled fastest bounds the true offset best). ``min_latency_s`` is the part of every
    frame's delay known in advance (the camera's own latency: a frame is sent that long after
    its capture), subtracted so that ``local`` is the capture time, not the fastest receipt.
    """

    def __init__(self, window_s: float = 1.0, min_latency_s: float = 0.0, step_s: float = 0.25,
                 late_hold_s: float = 10.0):
        self.window_s, self.min_latency_s = window_s, min_latency_s
        self.step_s, self.late_hold_s = step_s, late_hold_s
        self._seen: collections.deque[tuple[float, float]] = collections.deque()  # (received_s, offset_s)
        self._offset = math.inf
        self._last_offset: float | None = None
        self._step: tuple[float, float] | None = None  # (received_s, offset before it) of a latency step
        self.drift = 0.0  # d(offset)/d(receipt): 0 for a source on our clock, > 0 for a lagging simulator
        self.late_s = 0.0  # how much later than before its latest step the newest frame came

    def observe(self, stamp_s: float, received_s: float) -> None:
        offset = received_s - stamp_s
        self._lateness(offset, received_s)
        self._seen.append((received_s, offset))
        while self._seen[0][0] < received_s - self.window_s:
            self._seen.popleft()
        r, o = (np.array(x) for x in zip(*self._seen))
        self.drift = 0.0
        if len(r) >= 8 and np.ptp(r) > 0.5 * self.window_s:  # a slope from jitter alone is noise
            self.drift = float(np.clip(np.polyfit(r, o, 1)[0], 0.0, 0.9))
        self._offset = float(np.min(o + self.drift * (received_s - r)))

    @property
    def step_started_s(self) -> float | None:
        """When the current latency step began (receipt time), None when there is none."""
        return None if self._step is None else self._step[0]

    def forgive(self) -> None:
        """The current step is not lateness (the source's side stalled, e.g. a simulator behind the clock):
        the offset it reached is the stream's from now on."""
        self._step, self.late_s = None, 0.0

    def _lateness(self, offset: float, received_s: float) -> None:
        """A lagging link or encoder shows as a step: from one frame to the next the offset jumps by more
        than ``step_s`` (the frame came that much later than its stamp's spacing says) and stays up. A
        simulator falling behind the wall clock drifts instead (a few ms per frame) and is no step. From
        the step on, ``late_s`` is how far the offset stands above where it stood before; the step is
        over when that falls under ``step_s / 2`` or after ``late_hold_s`` (a lag that lasts longer is
        taken for the stream's new latency: without a clock shared with the camera a constant latency
        cannot be told from a clock offset)."""
        last, self._last_offset = self._last_offset, offset
        if last is None:
            return
        if self._step is None and offset - last > self.step_s:
            self._step = (received_s, last)
        if self._step is not None:
            self.late_s = max(0.0, offset - self._step[1])
            if self.late_s < 0.5 * self.step_s or received_s - self._step[0] > self.late_hold_s:
                self._step, self.late_s = None, 0.0

    @property
    def ready(self) -> bool:
        return bool(self._seen)

    @property
    def offset_s(self) -> float:
        return self._offset

    def local(self, stamp_s: float) -> float:
        if not self._seen:
            raise ValueError("ClockMap.local: no frame observed yet")
        return stamp_s + self._offset - self.min_latency_s


class MissionThread:
    """Runs calls on one daemon thread, in order; ``await call(fn, *args)``; ``busy_since_s``."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.busy_since_s: float | None = None
        self._thread = threading.Thread(target=self._main, name="mission", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            loop, future, fn, args = job
            self.busy_since_s = self._clock()
            try:
                result, error = fn(*args), None
            except BaseException as exc:
                result, error = None, exc
            self.busy_since_s = None
            try:
                loop.call_soon_threadsafe(_resolve, future, result, error)
            except RuntimeError:  # the loop closed while this call hung: nobody waits for it
                pass

    async def call(self, fn, *args):
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        self._jobs.put((loop, future, fn, args))
        return await future

    def close(self) -> None:
        self._jobs.put(None)  # a hung call keeps its daemon thread; nothing waits for it


def _resolve(future: asyncio.Future, result, error) -> None:
    if future.done():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)


class FrameRecorderThread:
    """``write(frame)`` queues a frame for ``recorder.write`` on a thread; drops when ``capacity`` waits."""

    def __init__(self, recorder, capacity: int = 16):
        self.recorder = recorder
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.dropped = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._main, name="video-recorder", daemon=True)
        self._thread.start()

    def write(self, frame) -> None:
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def _main(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if self.error is None:
                try:
                    self.recorder.write(frame)
                except Exception as exc:  # a bad frame stops recording, never the flight
                    self.error = f"{type(exc).__name__}: {exc}"

    def close(self, timeout_s: float = 5.0) -> None:
        self._queue.put(None)
        self._thread.join(timeout_s)


class TelemetryWatch:
    """The watcher's checks of one telemetry sample: ``step(now_s, tel, state, busy_s) -> (events, reason)``.

    Events: ``flight_mode`` on a change (with the mission ``state`` then), ``link_lost`` /
    ``link_regained``, ``battery_low`` once below ``low_battery_pct``. ``reason`` (else None)
    asks for the runner's emergency: telemetry silent for ``link_end_s``, one mission step busy
    for ``stall_s`` (``busy_s``: how long the current step has run, None when idle), the run
    past ``max_duration_s``. The first reason that applies wins, as in that order.
    """

    def __init__(self, link_end_s: float, stall_s: float, max_duration_s: float, low_battery_pct: float):
        self.link_end_s, self.stall_s, self.max_duration_s = link_end_s, stall_s, max_duration_s
        self.low_battery_pct = low_battery_pct
        self.mode: LinkFlightMode | None = None
        self.link_alive = True
        self.silent_since_s: float | None = None
        self.battery_logged = False

    def step(self, now_s: float, tel: VehicleTelemetry, state: str | None,
             busy_s: float | None) -> tuple[list[dict], str | None]:
        events: list[dict] = []
        if tel.flight_mode != self.mode:
            events.append({"t_s": now_s, "kind": "flight_mode", "mode": tel.flight_mode.value,
                           "previous": None if self.mode is None else self.mode.value, "state": state})
            self.mode = tel.flight_mode
        if tel.link_alive != self.link_alive:
            self.link_alive = tel.link_alive
            events.append({"t_s": now_s, "kind": "link_regained" if tel.link_alive else "link_lost"})
            self.silent_since_s = None if tel.link_alive else now_s
        if not self.battery_logged and math.isfinite(tel.battery_pct) and tel.battery_pct < self.low_battery_pct:
            self.battery_logged = True
            events.append({"t_s": now_s, "kind": "battery_low", "battery_pct": tel.battery_pct,
                           "threshold_pct": self.low_battery_pct})
        reasons = []
        if self.silent_since_s is not None and now_s - self.silent_since_s >= self.link_end_s:
            reasons.append(f"link lost for {now_s - self.silent_since_s:.1f} s")
        if busy_s is not None and busy_s > self.stall_s:
            reasons.append(f"mission stalled for {busy_s:.1f} s")
        if now_s > self.max_duration_s:
            reasons.append(f"time limit {self.max_duration_s:g} s")
        return events, (reasons[0] if reasons else None)


class SignalAborts:
    """SIGINT (Ctrl-C) and SIGTERM call ``on_abort(reason)`` while installed, so that the drone lands
    before the process ends; a second SIGINT calls ``on_land_now(reason)`` (land at once, no hover, no
    Hold first). ``install()`` / ``remove()`` on the running loop (a no-op off the main thread, where
    signal handlers cannot be set); ``remove()`` puts back the handlers that were there before (asyncio's
    own removal would leave Python's defaults: a SIGTERM while the run's record is written would kill
    the process before its summary)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_abort: Callable[[str], None], on_land_now: Callable[[str], None] | None = None):
        self.on_abort, self.on_land_now = on_abort, on_land_now
        self._installed: list[tuple[signal.Signals, object]] = []
        self.received: list[str] = []

    def install(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in self.SIGNALS:
            try:
                previous = signal.getsignal(sig)
                loop.add_signal_handler(sig, self._on_signal, sig)
                self._installed.append((sig, previous))
            except (RuntimeError, ValueError, NotImplementedError):  # not the main thread
                pass

    def _on_signal(self, sig: signal.Signals) -> None:
        self.received.append(sig.name)
        if sig == signal.SIGINT and self.received.count("SIGINT") >= 2 and self.on_land_now is not None:
            self.on_land_now(f"operator: land now (second {sig.name})")
        else:
            self.on_abort(f"operator abort ({sig.name})")

    def remove(self) -> None:
        loop = asyncio.get_running_loop()
        while self._installed:
            sig, previous = self._installed.pop()
            loop.remove_signal_handler(sig)
            if previous is not None:
                signal.signal(sig, previous)


class DelayLine:
    """Results (anything with ``stamp_s``) held until ``delay_s`` after their stamp: a perception latency
    to simulate on top of the real one (the oracle computes at once; ``OracleNoise.latency_s``).

    ``push(item)`` in arrival order; ``ready(now_s)`` -> the newest item now due (None when none is).
    With ``delay_s`` 0 an item is due as soon as it is pushed (its stamp is in the past).
    """

    def __init__(self, delay_s: float = 0.0):
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"DelayLine: delay_s must be a finite number >= 0, got {delay_s!r}")
        self.delay_s = float(delay_s)
        self._items: collections.deque = collections.deque()

    def __len__(self) -> int:
        return len(self._items)

    def push(self, item) -> None:
        self._items.append(item)

    def ready(self, now_s: float):
        out = None
        while self._items and self._items[0].stamp_s + self.delay_s <= now_s:
            out = self._items.popleft()
        return out
