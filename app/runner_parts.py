"""Pieces of the real-time runner (app/runner.py), each small enough to test on its own.

- :class:`PoseHistory`: a short history of odometry poses, interpolated at a frame's capture
  time (DESIGN "Pitfalls": pair each frame with the odometry at its capture time).
- :class:`ClockMap`: a video source's capture stamps on the runner's clock. The offset is the
  smallest ``receipt - stamp`` seen over a sliding window (the frame that travelled fastest
  bounds the true offset best), so the simulator's stamps (simulation seconds) and an
  OpenCV source's receipt stamps (``time.monotonic``) both land on ``time.monotonic``.
- :class:`SetpointStreamer`: sends the newest command at a fixed rate on its own timer, with a
  watchdog: a command older than ``watchdog_s`` is replaced by zero velocity (hover) and an
  event is raised once; the gaps between sends are measured.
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

from control.geometry import wrap_angle
from control.types import PoseNed, VelocityBodyFrd

from .telemetry import LinkFlightMode, VehicleTelemetry


class TruthMonitor(Protocol):
    """Ground truth a simulated run has (app/mission_cmd.py builds one from the simulator)."""

    def score(self, frame_index: int, part: str, area_target_pct: float) -> dict | None: ...

    def pose_and_clearance(self, frame_index: int | None) -> tuple[PoseNed | None, float | None]: ...

    def pop_events(self) -> list[dict]: ...  # simulator events, ``time_s`` in simulation seconds


class PoseHistory:
    """(t_s, PoseNed) of the last ``keep_s`` seconds; ``at(t)`` interpolates (yaw on the circle)."""

    def __init__(self, keep_s: float = 3.0, max_extrapolate_s: float = 0.2):
        self.keep_s, self.max_extrapolate_s = keep_s, max_extrapolate_s
        self._items: collections.deque[tuple[float, PoseNed]] = collections.deque()

    def add(self, t_s: float, pose: PoseNed) -> None:
        if self._items and t_s <= self._items[-1][0]:
            return
        self._items.append((float(t_s), pose))
        while self._items and self._items[0][0] < t_s - self.keep_s:
            self._items.popleft()

    def __len__(self) -> int:
        return len(self._items)

    def at(self, t_s: float) -> PoseNed | None:
        """The pose at ``t_s``; the nearest end within ``max_extrapolate_s`` outside the history, else None."""
        items = self._items
        if not items:
            return None
        if t_s <= items[0][0]:
            return items[0][1] if items[0][0] - t_s <= self.max_extrapolate_s else None
        if t_s >= items[-1][0]:
            return items[-1][1] if t_s - items[-1][0] <= self.max_extrapolate_s else None
        times = [t for t, _ in items]
        i = int(np.searchsorted(times, t_s))
        (t0, a), (t1, b) = items[i - 1], items[i]
        w = (t_s - t0) / (t1 - t0)
        p = (1 - w) * a.position_m + w * b.position_m
        yaw = a.yaw_rad + w * float(wrap_angle(b.yaw_rad - a.yaw_rad))
        return PoseNed(float(p[0]), float(p[1]), float(p[2]), float(wrap_angle(yaw)))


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

    def __init__(self, window_s: float = 1.0, min_latency_s: float = 0.0):
        self.window_s, self.min_latency_s = window_s, min_latency_s
        self._seen: collections.deque[tuple[float, float]] = collections.deque()  # (received_s, offset_s)
        self._offset = math.inf
        self.drift = 0.0  # d(offset)/d(receipt): 0 for a source on our clock, > 0 for a lagging simulator

    def observe(self, stamp_s: float, received_s: float) -> None:
        self._seen.append((received_s, received_s - stamp_s))
        while self._seen[0][0] < received_s - self.window_s:
            self._seen.popleft()
        r, o = (np.array(x) for x in zip(*self._seen))
        self.drift = 0.0
        if len(r) >= 8 and np.ptp(r) > 0.5 * self.window_s:  # a slope from jitter alone is noise
            self.drift = float(np.clip(np.polyfit(r, o, 1)[0], 0.0, 0.9))
        self._offset = float(np.min(o + self.drift * (received_s - r)))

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


GAP_EVENT_S = 0.1  # a setpoint gap longer than this is logged (DESIGN: keep p99 < 100 ms)


class SetpointStreamer:
    """The newest command, sent every ``1 / rate_hz`` s; zero once it is older than ``watchdog_s``.

    ``set(cmd, t)`` gives the mission's command made at ``t`` (runner clock); ``set(None, t)`` stops
    streaming (the autopilot flies by itself: takeoff, hold, land). ``on_event`` gets the
    watchdog's events (tripped / cleared). ``gaps_s`` are the intervals between sends.
    """

    def __init__(self, send: Callable, clock: Callable[[], float], rate_hz: float = 25.0,
                 watchdog_s: float = 0.3, on_event: Callable[[dict], None] = lambda e: None):
        if rate_hz < 20.0:
            raise ValueError(f"SetpointStreamer: rate_hz {rate_hz} < 20 Hz (PX4 needs >= 2 Hz, MAVSDK streams 20)")
        self._send, self._clock, self.period_s, self.watchdog_s = send, clock, 1.0 / rate_hz, watchdog_s
        self._on_event = on_event
        self._cmd: VelocityBodyFrd | None = None
        self._cmd_t = -math.inf
        self.tripped = False
        self.trips = 0
        self.sent = 0
        self.last_sent: VelocityBodyFrd | None = None
        self.last_sent_t: float | None = None
        self.gaps_s: list[float] = []
        self.send_errors = 0
        self.long_gaps = 0
        self._gap_event_t = -math.inf

    @property
    def streaming(self) -> bool:
        return self._cmd is not None

    def set(self, cmd: VelocityBodyFrd | None, t_s: float) -> None:
        self._cmd, self._cmd_t = cmd, t_s

    def hover(self) -> None:
        """Zero velocity from now on, never stale (the runner's own emergency hover)."""
        self.set(VelocityBodyFrd.zero(), math.inf)

    def command_now(self, now_s: float) -> VelocityBodyFrd | None:
        """What to send now (the watchdog applied), raising its events on a change."""
        if self._cmd is None:
            self.tripped = False
            return None
        stale = now_s - self._cmd_t > self.watchdog_s
        if stale != self.tripped:
            self.tripped = stale
            self.trips += stale
            self._on_event({"t_s": now_s, "kind": "watchdog" if stale else "watchdog_cleared",
                            "command_age_s": round(now_s - self._cmd_t, 3), "timeout_s": self.watchdog_s})
        return VelocityBodyFrd.zero() if stale else self._cmd

    def _check_gap(self, now_s: float, gap_s: float) -> None:
        """An event for a gap over ``GAP_EVENT_S`` (at most one a second, with the count since)."""
        if gap_s <= GAP_EVENT_S:
            return
        self.long_gaps += 1
        if now_s - self._gap_event_t >= 1.0:
            self._gap_event_t = now_s
            self._on_event({"t_s": now_s, "kind": "setpoint_gap", "gap_ms": round(gap_s * 1e3, 1),
                            "gaps_over_100ms": self.long_gaps})

    async def run(self) -> None:
        """The timer loop (absolute schedule: a late send does not shift the next ones)."""
        next_s = self._clock()
        while True:
            now = self._clock()
            cmd = self.command_now(now)
            if cmd is not None:
                try:
                    await self._send(cmd)
                except Exception:  # a dead link: keep the timer, count it; the watcher ends the run
                    self.send_errors += 1
                else:
                    t = time.monotonic()
                    if self.last_sent_t is not None:
                        self.gaps_s.append(t - self.last_sent_t)
                        self._check_gap(now, t - self.last_sent_t)
                    self.last_sent, self.last_sent_t = cmd, t
                    self.sent += 1
            else:
                self.last_sent_t = None  # gaps are measured while streaming only
            next_s += self.period_s
            delay = next_s - self._clock()
            if delay < -self.period_s:  # far behind (a stalled machine): resynchronise
                next_s, delay = self._clock(), 0.0
            await asyncio.sleep(max(0.0, delay))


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
    before the process ends; ``install()`` / ``remove()`` on the running loop (a no-op off the main
    thread, where signal handlers cannot be set)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_abort: Callable[[str], None]):
        self.on_abort = on_abort
        self._installed: list[signal.Signals] = []

    def install(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in self.SIGNALS:
            try:
                loop.add_signal_handler(sig, self.on_abort, f"operator abort ({sig.name})")
                self._installed.append(sig)
            except (RuntimeError, ValueError, NotImplementedError):  # not the main thread
                pass

    def remove(self) -> None:
        loop = asyncio.get_running_loop()
        while self._installed:
            loop.remove_signal_handler(self._installed.pop())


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
