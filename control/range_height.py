"""Height above home from a downward rangefinder, for the safety filter's altitude floor.

Odometry's height drifts (a random walk: 0.3-0.4 m after 260 s measured in a lockstep CNN flight
of the coupe, where the floor, checked in odometry, then kept the drone too high for the low
wheels). A rangefinder measures the distance to what is below, which drift cannot move.
``RangeHeight`` remembers the reading while the drone stands at home (the sensor's height above
the ground there, e.g. 0.3 m at the body's centre) and turns later readings into height above
home: ``range - rest``. Over the car the range is shorter, so the floor keeps the drone that
much higher above the roof than above the ground: the safe side.
"""

from __future__ import annotations

import math


class RangeHeight:
    """``update(range_m, on_ground) -> height above home (m) or None`` (no fresh reading / no rest yet)."""

    def __init__(self):
        self.rest_m: float | None = None
        self._flown = False

    def update(self, range_m: float, on_ground: bool) -> float | None:
        if range_m is None or not math.isfinite(range_m):
            return None
        if on_ground and not self._flown:
            self.rest_m = float(range_m)  # the newest reading at home, before the first take-off
        elif not on_ground:
            self._flown = True
        return None if self.rest_m is None else float(range_m) - self.rest_m
