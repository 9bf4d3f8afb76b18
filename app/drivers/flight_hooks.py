"""Where a fault may enter a lockstep flight: the seam app/drivers/lockstep.py ``_Flight`` calls, and nothing else.

``FlightHooks`` is the identity: a flight given it (the default) flies exactly as one given none.
``mavinspect faults`` (app/faults/fault_cases.py) subclasses it to inject one fault when the mission first
enters a phase. The hooks see only what a real fault would change, at the place it would change it:

- :meth:`attach`: once, when the flight is built (it may wrap ``flight.link`` or its ``port``, or a
  method of ``flight.mission``: a link that drops out, an autopilot that refuses, a state that raises);
- :meth:`frames`: the camera frames now delivered, before perception and the video recording
  (a frozen or stopped stream);
- :meth:`perceived`: the perception's results ``[(available_s, detections, frame), ...]`` (NaN or
  out-of-image keypoints, nothing seen, a wrong part);
- :meth:`tick`: one mission tick, ``step(tick_input) -> TickResult``; returning None says the step
  has not returned yet (a hung step: the driver keeps the setpoint stream and its watchdog going,
  and calls again on the next tick);
- :meth:`done`: after each control step; True ends the flight (the case's outcome is decided).

Invariant: mission/ and control/ never see a hook; a fault reaches the mission only through its
inputs (or a wrapped method of the one mission object the flight owns).
"""

from __future__ import annotations


class FlightHooks:
    """The no-fault hooks (identity everywhere)."""

    def attach(self, flight) -> None:
        pass

    def frames(self, now_s: float, frames: list) -> list:
        return frames

    def perceived(self, now_s: float, results: list) -> list:
        return results

    def tick(self, now_s: float, step, tick_input):
        return step(tick_input)

    def done(self, now_s: float) -> bool:
        return False


NO_FAULTS = FlightHooks()
