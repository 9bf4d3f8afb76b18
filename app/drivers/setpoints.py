"""The setpoint stream: the mission's newest command sent at a fixed rate, with the command watchdog.

The mission ticks at 20 Hz, but the autopilot must hear a setpoint at least every
``COM_OF_LOSS_T`` whatever the mission does, and a command the mission stopped refreshing
(a slow or hung tick) must not keep flying the drone toward the car. So the stream runs on
its own schedule (``SETPOINT_HZ``) and sends the newest command until it is older than
``watchdog_s``; from then on zero velocity (hover), with a ``watchdog`` event once and a
``watchdog_cleared`` event when a fresh command arrives.

:class:`SetpointStream` is that policy, one for every driver; :class:`SetpointStreamer` runs it on
an asyncio timer (real time: app/drivers/runner.py), :class:`LockstepSetpoints` on simulated time (every
control step asks whether a send is due: app/drivers/lockstep.py), so a lockstep evaluation sees the same
25 Hz stream and the same watchdog as a flight.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Callable

from control.types import VelocityBodyFrd

SETPOINT_HZ = 25.0  # >= 20 Hz (PX4 needs >= 2 Hz; MAVSDK re-sends at 20 Hz itself)
WATCHDOG_S = 0.3  # a command older than this is replaced by zero velocity (hover)
GAP_EVENT_S = 0.1  # a setpoint gap longer than this is logged (docs/design.md "Data flow")


class SetpointStream:
    """The newest command and the watchdog over it; the drivers' schedulers call :meth:`command_now`.

    ``set(cmd, t)`` gives the mission's command made at ``t`` (the driver's clock); ``set(None, t)``
    stops streaming (the autopilot flies by itself: takeoff, hold, land). ``on_event`` gets the
    watchdog's events (tripped / cleared) and long gaps. ``gaps_s`` are the intervals between sends.
    """

    def __init__(self, rate_hz: float = SETPOINT_HZ, watchdog_s: float = WATCHDOG_S,
                 on_event: Callable[[dict], None] = lambda e: None):
        if rate_hz < 20.0:
            raise ValueError(f"SetpointStream: rate_hz {rate_hz} < 20 Hz (PX4 needs >= 2 Hz, MAVSDK streams 20)")
        self.period_s, self.watchdog_s, self._on_event = 1.0 / rate_hz, watchdog_s, on_event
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

    def _record_send(self, now_s: float, cmd: VelocityBodyFrd, sent_t: float) -> None:
        """A send went out at ``sent_t`` (the clock gaps are measured on)."""
        if self.last_sent_t is not None:
            gap = sent_t - self.last_sent_t
            self.gaps_s.append(gap)
            self._check_gap(now_s, gap)
        self.last_sent, self.last_sent_t = cmd, sent_t
        self.sent += 1

    def _check_gap(self, now_s: float, gap_s: float) -> None:
        """An event for a gap over ``GAP_EVENT_S`` (at most one a second, with the count since)."""
        if gap_s <= GAP_EVENT_S:
            return
        self.long_gaps += 1
        if now_s - self._gap_event_t >= 1.0:
            self._gap_event_t = now_s
            self._on_event({"t_s": now_s, "kind": "setpoint_gap", "gap_ms": round(gap_s * 1e3, 1),
                            "gaps_over_100ms": self.long_gaps})


class SetpointStreamer(SetpointStream):
    """The stream on an asyncio timer: ``await send(cmd)`` every period (gaps on ``time.monotonic``)."""

    def __init__(self, send: Callable, clock: Callable[[], float], rate_hz: float = SETPOINT_HZ,
                 watchdog_s: float = WATCHDOG_S, on_event: Callable[[dict], None] = lambda e: None):
        super().__init__(rate_hz, watchdog_s, on_event)
        self._send, self._clock = send, clock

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
                    self._record_send(now, cmd, time.monotonic())
            else:
                self.last_sent_t = None  # gaps are measured while streaming only
            next_s += self.period_s
            delay = next_s - self._clock()
            if delay < -self.period_s:  # far behind (a stalled machine): resynchronise
                next_s, delay = self._clock(), 0.0
            await asyncio.sleep(max(0.0, delay))


class LockstepSetpoints(SetpointStream):
    """The stream on simulated time: :meth:`step` each control step sends when a period is due."""

    def __init__(self, send: Callable[[float, VelocityBodyFrd], None], rate_hz: float = SETPOINT_HZ,
                 watchdog_s: float = WATCHDOG_S, on_event: Callable[[dict], None] = lambda e: None):
        super().__init__(rate_hz, watchdog_s, on_event)
        self._send = send
        self._next_s = 0.0

    def step(self, now_s: float) -> None:
        if now_s + 1e-9 < self._next_s:
            return
        while self._next_s <= now_s + 1e-9:
            self._next_s += self.period_s
        cmd = self.command_now(now_s)
        if cmd is None:
            self.last_sent_t = None
            return
        self._send(now_s, cmd)
        self._record_send(now_s, cmd, now_s)
