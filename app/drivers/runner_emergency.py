"""The real-time runner's way out: hover, leave offboard (Hold), land, wait for the ground.

``RunnerEmergency`` is a part of :class:`app.drivers.runner.RealtimeRunner` (a mixin: it reads the
runner's link, setpoint streamer, configuration, mission and its done/outcome state) holding the one
sequence every runner-handled failure ends in, and the link actions it shares with the mission:

- :meth:`emergency` (once; later calls keep the first reason) starts :meth:`_emergency_now`: hover on
  zero setpoints for ``hover_s`` if in offboard, Hold, Land, then wait until landed and disarmed (or the
  link is dead) for ``land_timeout_s``, and end the run;
- :meth:`land_now` (a second SIGINT) skips the hover and the Hold;
- :meth:`_act`: one link action at a time; once an emergency began only its own actions go out (the
  mission's are dropped and logged), and an offboard refusal starts the emergency.

The lockstep runner's counterpart on simulated time is app/drivers/lockstep_emergency.py.
"""

from __future__ import annotations

import asyncio
import contextlib

from mission.observation import Action

from app.drivers.mission_tick import perform_action
from app.links.telemetry import LinkFlightMode


class RunnerEmergency:
    """The emergency sequence and the link actions of ``RealtimeRunner`` (which sets every attribute used here)."""

    def request_abort(self, reason: str = "operator abort") -> None:
        """Operator abort (SIGINT does this): hover, stop offboard, land, end."""
        self.emergency(reason)

    def land_now(self, reason: str = "operator: land now") -> None:
        """The operator insists (a second SIGINT): land at once, skipping the emergency's hover and Hold."""
        self.event({"t_s": self.now(), "kind": "land_now", "reason": reason})
        if self.emergency_reason is None:
            self.emergency(reason)
        self._land_now.set()
        if not self.done.is_set():
            asyncio.get_running_loop().create_task(self._act(Action.LAND, by_emergency=True))

    def emergency(self, reason: str) -> None:
        if self.emergency_reason is None and not self.done.is_set():
            self.emergency_reason = reason
            self._emergency_task = asyncio.get_running_loop().create_task(self._emergency_now(reason))

    async def _emergency_now(self, reason: str) -> None:
        """Hover, leave offboard (Hold), land, and wait for the ground (unless the link is dead)."""
        self.emergency_reason = self.emergency_reason or reason
        self.event({"t_s": self.now(), "kind": "emergency", "reason": reason})
        self.outcome = f"aborted: {reason}"
        if self.streamer.streaming:
            self.streamer.hover()
        async with self._act_lock:  # an action in flight (a take-off) ends first; the mission's later ones drop
            tel = self.link.telemetry()
        # Armed (or an arm sent: the flag can lag its ack) counts as flying: 1 s into a take-off the link may
        # not say in the air yet (a SIGTERM there left the drone climbing); LAND on the ground only disarms.
        if tel.link_alive and (tel.in_air or tel.armed or self._arm_sent):
            if tel.flight_mode == LinkFlightMode.OFFBOARD:  # hover on the zero setpoints first
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._land_now.wait(), self.cfg.hover_s)
            if not self._land_now.is_set():
                await self._act(Action.HOLD, by_emergency=True)
            self.streamer.set(None, self.now())
            await self._act(Action.LAND, by_emergency=True)
            # Down means landed AND disarmed (the autopilot disarms on the ground): just after take-off the
            # link's landed state can still say 'on the ground' from before it (a SIGINT at take-off ended
            # the run there with the drone descending in LAND and its simulator stopped with the app)
            await self.link.wait_for(lambda t: (t.landed and not t.armed) or not t.link_alive,
                                     self.cfg.land_timeout_s)
        self.streamer.set(None, self.now())
        self.mission_end_s = self.now()
        self.done.set()

    async def _act(self, action: Action, by_emergency: bool = False) -> None:
        """One link action, after any still in flight; once an emergency began, only its own."""
        def wanted() -> bool:
            return by_emergency or self.emergency_reason is None

        async with self._act_lock:
            if not wanted():
                events = [{"t_s": self.now(), "kind": "action_dropped", "action": action.value,
                           "reason": f"emergency: {self.emergency_reason}"}]
            else:
                self._arm_sent = self._arm_sent or action is Action.TAKEOFF
                try:
                    events = await asyncio.wait_for(perform_action(self.link, action, self.now(),
                                                                   self.mission.cfg.takeoff.altitude_m, wanted),
                                                    self.cfg.command_timeout_s)
                except TimeoutError:
                    events = [{"t_s": self.now(), "kind": "action_failed", "action": action.value,
                               "error": "timed out"}]
        for e in events:
            self.event(e)
        if events and events[0]["kind"] == "offboard_rejected":
            self.emergency(f"offboard rejected: {events[0]['error']}")
