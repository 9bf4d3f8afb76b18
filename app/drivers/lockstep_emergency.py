"""The real-time runner's emergency path on simulated time, for the lockstep driver (app/drivers/lockstep.py).

The real-time runner (app/drivers/runner.py) handles what the mission cannot see: a mission step that
raises, one that stalls for ``stall_s``, a link silent for ``link_end_s`` (runner_parts.TelemetryWatch
decides, the runner's ``emergency`` acts: hover ``hover_s`` on zero setpoints when in offboard, Hold,
land, wait for the ground unless the link is dead). :class:`LockstepEmergency` is the same decision
(the same ``TelemetryWatch``, the same ``RunnerConfig`` values) and the same sequence, stepped by
the lockstep loop, so that a lockstep flight meets those faults as a real-time one does.

Invariants: once started, the mission is never ticked again (a step that outlives an emergency is
ignored, as in the runner); the emergency only streams zero velocity, then stops streaming.
"""

from __future__ import annotations

import math

from mission.observation import Action

from app.drivers.mission_tick import perform_action
from app.drivers.runner_config import RunnerConfig
from app.drivers.runner_parts import TelemetryWatch


class LockstepEmergency:
    """``watch(now, tel, state, busy_s)`` each mission period; ``start(now, reason)``; ``step(now)`` each
    control step while ``active``; ``finished`` once on the ground (or the link is dead)."""

    def __init__(self, link, streamer, log, altitude_m: float, run_now, cfg: RunnerConfig = RunnerConfig(),
                 low_battery_pct: float = 0.0):
        self.link, self.streamer, self.log, self.cfg = link, streamer, log, cfg
        self.altitude_m, self.run_now = altitude_m, run_now
        self.watcher = TelemetryWatch(cfg.link_end_s, cfg.stall_s, math.inf, low_battery_pct)
        self.reason: str | None = None
        self.finished = False
        self._land_at_s: float | None = None  # when Hold + land go out (after the hover)
        self._landing_since_s: float | None = None

    @property
    def active(self) -> bool:
        return self.reason is not None

    def watch(self, now_s: float, tel, state: str | None, busy_s: float | None) -> None:
        events, reason = self.watcher.step(now_s, tel, state, busy_s)
        for e in events:
            self.log.event({**e, "source": "runner"})
        if reason is not None:
            self.start(now_s, reason)

    def start(self, now_s: float, reason: str) -> None:
        if self.active:
            return
        self.reason = reason
        self.log.event({"t_s": now_s, "kind": "emergency", "source": "runner", "reason": reason})
        tel = self.link().telemetry()
        if self.streamer.streaming:
            self.streamer.hover()
        if not (tel.link_alive and tel.in_air):
            self._stop(now_s)
            return
        offboard = tel.flight_mode.value == "offboard"
        self._land_at_s = now_s + (self.cfg.hover_s if offboard else 0.0)

    def step(self, now_s: float) -> None:
        if not self.active or self.finished:
            return
        if self._land_at_s is not None and now_s + 1e-9 >= self._land_at_s:
            self._land_at_s = None
            self._act(Action.HOLD, now_s)
            self.streamer.set(None, now_s)
            self._act(Action.LAND, now_s)
            self._landing_since_s = now_s
        if self._landing_since_s is not None:
            tel = self.link().telemetry()
            if tel.landed or not tel.link_alive or now_s - self._landing_since_s >= self.cfg.land_timeout_s:
                self._stop(now_s)

    def _act(self, action: Action, now_s: float) -> None:
        for e in self.run_now(perform_action(self.link(), action, now_s, self.altitude_m)):
            self.log.event({**e, "source": "runner"})

    def _stop(self, now_s: float) -> None:
        self.streamer.set(None, now_s)
        self.finished = True
