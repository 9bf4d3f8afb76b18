"""What every vehicle link reports: one telemetry snapshot type, one flight-mode enum, one cache.

``VehicleTelemetry`` is the latest state a link knows (odometry pose in local
NED, NED velocity, armed / in-air / landed, flight mode, battery), the same for
``MavsdkLink`` (a real PX4, PX4 SITL, our simulator over MAVLink) and ``SimLink``
(in-process lockstep). ``TelemetryCache`` holds it for an asyncio link and wakes
``wait_for`` on every update, so callers wait on telemetry conditions, never on
bare sleeps (STYLE.md: "Async at the edges").
"""

from __future__ import annotations

import asyncio
import enum
import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from control.types import PoseNed

# No telemetry for this long and the link is reported dead (MAVSDK's own heartbeat timeout is 3 s;
# position arrives at >= 10 Hz from PX4, so 1.5 s of silence already means trouble).
LINK_LOSS_S = 1.5
# ``wait_for`` re-checks its predicate at least this often, so time-based conditions
# (e.g. the link going silent) are seen without an update arriving.
WAIT_RECHECK_S = 0.25


class LinkFlightMode(enum.Enum):
    """The flight modes the app tells apart; any other autopilot mode is OTHER."""

    OFFBOARD = "offboard"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    RETURN = "return"
    POSCTL = "posctl"
    OTHER = "other"
    UNKNOWN = "unknown"  # nothing heard yet

    @staticmethod
    def from_name(name: str) -> "LinkFlightMode":
        """From a PX4 / MAVSDK / sitl mode name (``HOLD``, ``RETURN_TO_LAUNCH``, ``OFFBOARD``...)."""
        return _BY_NAME.get(name.upper(), LinkFlightMode.OTHER)


_BY_NAME = {"OFFBOARD": LinkFlightMode.OFFBOARD, "HOLD": LinkFlightMode.HOLD, "LOITER": LinkFlightMode.HOLD,
            "TAKEOFF": LinkFlightMode.TAKEOFF, "LAND": LinkFlightMode.LAND, "RETURN": LinkFlightMode.RETURN,
            "RETURN_TO_LAUNCH": LinkFlightMode.RETURN, "RTL": LinkFlightMode.RETURN,
            "POSCTL": LinkFlightMode.POSCTL, "UNKNOWN": LinkFlightMode.UNKNOWN}


RANGE_MAX_AGE_S = 0.5  # a rangefinder reading older than this (vs the position) is not used


@dataclass(frozen=True)
class VehicleTelemetry:
    """The latest snapshot of a vehicle, as a link reports it (odometry, not truth).

    ``stamp_s`` is the link's clock: simulation seconds for ``SimLink``,
    ``time.monotonic()`` of the newest position for ``MavsdkLink``.
    """

    stamp_s: float
    pose: PoseNed
    velocity_ned_m_s: tuple[float, float, float]
    armed: bool
    in_air: bool
    landed: bool
    flight_mode: LinkFlightMode
    battery_pct: float
    link_alive: bool
    # Downward rangefinder (MAVLink DISTANCE_SENSOR): metres, and when it was read (the link's clock);
    # NaN without one, or when its last reading was out of range.
    range_down_m: float = math.nan
    range_stamp_s: float = math.nan
    # Forward ranger (DISTANCE_SENSOR facing forward): the nearest surface ahead, as above.
    range_forward_m: float = math.nan
    range_forward_stamp_s: float = math.nan

    @property
    def fresh_range_m(self) -> float:
        """``range_down_m`` if it is at most ``RANGE_MAX_AGE_S`` older than the position; else NaN."""
        return self.range_down_m if abs(self.stamp_s - self.range_stamp_s) <= RANGE_MAX_AGE_S else math.nan

    @property
    def fresh_range_forward_m(self) -> float:
        """``range_forward_m`` if it is at most ``RANGE_MAX_AGE_S`` older than the position; else NaN."""
        fresh = abs(self.stamp_s - self.range_forward_stamp_s) <= RANGE_MAX_AGE_S
        return self.range_forward_m if fresh else math.nan

    @staticmethod
    def unknown() -> "VehicleTelemetry":
        nan = math.nan
        return VehicleTelemetry(nan, PoseNed(nan, nan, nan, nan), (nan, nan, nan), False, False, False,
                                LinkFlightMode.UNKNOWN, nan, False)

    @property
    def altitude_m(self) -> float:
        """Height above the EKF origin (home, where the vehicle was when it started), metres up."""
        return -self.pose.down_m

    @property
    def velocity_ned(self) -> np.ndarray:
        return np.array(self.velocity_ned_m_s)

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.pose.north_m) and math.isfinite(self.pose.yaw_rad)


Predicate = Callable[[VehicleTelemetry], bool]


class TelemetryCache:
    """The newest ``VehicleTelemetry`` of an asyncio link; ``update`` wakes every ``wait_for``.

    Updates come from the link's subscription tasks on the event loop's thread.
    ``link_alive`` is true while the last update is younger than ``loss_s``
    (measured on ``clock``, monotonic seconds).
    """

    def __init__(self, loss_s: float = LINK_LOSS_S, clock: Callable[[], float] = time.monotonic):
        self._snapshot = VehicleTelemetry.unknown()
        self._loss_s = loss_s
        self._clock = clock
        self._last_rx_s = -math.inf
        self._changed = asyncio.Event()
        self.updates = 0

    def update(self, **fields) -> None:
        """Replace some fields of the snapshot (e.g. ``armed=True``) and wake the waiters."""
        self._snapshot = replace(self._snapshot, **fields)
        self._last_rx_s = self._clock()
        self.updates += 1
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    def get(self) -> VehicleTelemetry:
        alive = self._clock() - self._last_rx_s < self._loss_s
        snap = self._snapshot
        return snap if snap.link_alive == alive else replace(snap, link_alive=alive)

    async def wait_for(self, predicate: Predicate, timeout_s: float) -> bool:
        """True as soon as ``predicate(snapshot)`` holds; False after ``timeout_s`` (clock seconds)."""
        end = self._clock() + timeout_s
        while not predicate(self.get()):
            left = end - self._clock()
            if left <= 0:
                return False
            changed = self._changed
            try:
                await asyncio.wait_for(changed.wait(), min(left, WAIT_RECHECK_S))
            except TimeoutError:
                pass
        return True
