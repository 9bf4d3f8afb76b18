"""Height above home from a downward rangefinder, for the safety filter's altitude floor.

Odometry's height drifts (a random walk: 0.3-0.4 m after 260 s measured in a lockstep CNN flight
of the coupe, enough for a floor checked in odometry to keep the drone too high for the low
wheels). A rangefinder measures the distance to what is below, which drift cannot move.
``RangeHeight`` averages the readings while the drone stands disarmed at home (the sensor's
height above the ground there, e.g. 0.3 m at the body's centre) and turns later readings into
height above home: ``range - rest``. Only disarmed readings count: a landed state can still say
"on the ground" while the motors lift the drone (measured in a lockstep coupe flight: a rest
updated until the take-off is detected comes out 0.23 m high, and the floor keeps the wheels'
approach 0.3 m up). Over the car the range is shorter, so the floor keeps the drone that
much higher above the roof than above the ground: the safe side.
"""

from __future__ import annotations

import math


class RangeHeight:
    """``update(range_m, at_rest) -> height above home (m) or None`` (no fresh reading / no rest yet).

    ``at_rest``: the vehicle is disarmed on the ground. Readings at rest before the first arming
    are averaged into ``rest_m``; later ones (after a landing elsewhere, e.g.) do not move it.
    """

    def __init__(self):
        self.rest_m: float | None = None
        self._sum, self._n, self._left_home = 0.0, 0, False

    def update(self, range_m: float, at_rest: bool) -> float | None:
        if not at_rest:
            self._left_home = True
        if range_m is None or not math.isfinite(range_m):
            return None
        if at_rest and not self._left_home:
            self._sum, self._n = self._sum + float(range_m), self._n + 1
            self.rest_m = self._sum / self._n
        return None if self.rest_m is None else float(range_m) - self.rest_m
