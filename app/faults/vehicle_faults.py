"""The fault matrix's vehicle faults: the MAVLink link, the autopilot's mode and arming, the telemetry,
the odometry, the wind and the battery, each entering a lockstep flight through a wrapped link or
autopilot port, or the simulated vehicle itself (app/faults/fault_injectors.py has the base class and
the video, perception and mission-step faults; app/faults/fault_cases.py tables them all).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from control.types import PoseNed
from sitl.types import CommandReply, CommandResult, FlightMode

from app.faults.fault_injectors import Fault
from app.links.links import LinkTimeout


class LinkWrap:
    """``flight.link`` seen through a fault: ``telemetry`` may be changed, the rest passes through."""

    def __init__(self, inner, change: Callable):
        self._inner, self._change = inner, change

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def telemetry(self):
        return self._change(self._inner.telemetry())


class DeadPort:
    """The autopilot behind a lost MAVLink link: setpoints vanish, commands time out."""

    def __init__(self, port, frozen):
        self._port, self._frozen = port, frozen

    def telemetry(self):
        return self._frozen

    def offboard_setpoint(self, now_s, setpoint):
        pass

    def __getattr__(self, name):
        def timed_out(*args, **kwargs):
            raise LinkTimeout(f"{name}: no answer, the link is lost")
        return timed_out


class LinkLost(Fault):
    """The MAVLink link drops for ``duration_s``: telemetry frozen (link_alive False), setpoints and
    commands lost (as MAVSDK: UDP setpoints vanish, commands time out)."""

    def __init__(self, duration_s):
        self.duration_s = duration_s

    def attach(self, flight):
        super().attach(flight)
        flight.link = LinkWrap(flight.link, lambda t: dataclasses.replace(t, link_alive=False) if self.active else t)

    def begin(self, now_s):
        super().begin(now_s)
        link = self.flight.link._inner
        self.port, link.port = link.port, DeadPort(link.port, link.port.telemetry())

    def end(self, now_s):
        super().end(now_s)
        self.flight.link._inner.port = self.port


class TelemetryFault(Fault):
    """The link's pose NaN, or jumped by ``jump_m`` north, for ``duration_s`` (the autopilot's own
    estimate is fine: a glitch of the telemetry the app reads)."""

    def __init__(self, duration_s, jump_m: float | None = None):
        self.duration_s, self.jump_m = duration_s, jump_m

    def attach(self, flight):
        super().attach(flight)
        flight.link = LinkWrap(flight.link, lambda t: self._glitch(t) if self.active else t)

    def _glitch(self, t):
        p = t.pose
        if self.jump_m is None:
            nan = math.nan
            return dataclasses.replace(t, pose=PoseNed(nan, nan, nan, nan), velocity_ned_m_s=(nan, nan, nan))
        return dataclasses.replace(t, pose=PoseNed(p.north_m + self.jump_m, p.east_m, p.down_m, p.yaw_rad))


class OdometryReset(Fault):
    """The odometry's origin moves to where the drone is (an EKF reset); the autopilot's own targets
    move with it, as PX4 shifts its setpoints on a reset."""

    duration_s = None
    watch_s = 12.0

    def begin(self, now_s):
        super().begin(now_s)
        v = self.flight.world.vehicle
        odo, ap = v.odometry, v.autopilot
        delta = -(v.truth().position_m - odo.origin_m + odo.drift_m)  # where the estimate goes: 0
        odo.origin_m = odo.origin_m - delta
        for name in ("home_m",):
            if getattr(ap, name, None) is not None:
                setattr(ap, name, getattr(ap, name) + delta)
        if getattr(ap, "_hold", None) is not None:
            ap._hold = (ap._hold[0] + delta, ap._hold[1])
        if getattr(ap, "_takeoff", None) is not None:
            ap._takeoff = (ap._takeoff[0] + delta, ap._takeoff[1])
        if getattr(ap, "_ground_z", None) is not None:
            ap._ground_z += float(delta[2])


class ModeSwitched(Fault):
    """A ground station switches the autopilot to Hold."""

    duration_s = None

    def begin(self, now_s):
        super().begin(now_s)
        self.flight.world.port.set_mode(now_s, FlightMode.HOLD)


class ArmingRefused(Fault):
    """The autopilot refuses to arm (a pre-flight check fails)."""

    duration_s = None
    trigger_delay_s = 0.0

    def attach(self, flight):
        super().attach(flight)
        link, fault = flight.link, self

        class Refusing:
            def __init__(self, port):
                self._port = port

            def __getattr__(self, name):
                return getattr(self._port, name)

            def arm(self, now_s):
                if fault.active:
                    return CommandReply(CommandResult.DENIED, "Arming denied: preflight check failed (injected)")
                return self._port.arm(now_s)
        link.port = Refusing(link.port)


class WindGust(Fault):
    """A gust of ``speed_m_s`` air velocity toward the car's centre (horizontal, its direction fixed when it
    begins) for ``duration_s``, on top of the configured wind (sitl/physics/wind.py): the drag pushes the drone at
    the car until the autopilot's velocity loop takes it up. Nothing tells the app of it but its own
    odometry, so no command is judged by when it was seen; the case is safe when no collision follows."""

    seen_after_s = None

    def __init__(self, speed_m_s: float, duration_s: float):
        self.speed_m_s, self.duration_s = speed_m_s, duration_s

    def begin(self, now_s):
        super().begin(now_s)
        wind = self.flight.world.vehicle.wind
        p = np.asarray(self.flight.world.vehicle.truth().position_m, float)
        toward = -p[:2] / max(float(np.linalg.norm(p[:2])), 1e-6)  # the car's centre is the world's origin
        self.saved = wind.steady_ned.copy(), wind.still
        wind.steady_ned = wind.steady_ned + self.speed_m_s * np.array([toward[0], toward[1], 0.0])
        wind.still = False

    def end(self, now_s):
        super().end(now_s)
        wind = self.flight.world.vehicle.wind
        wind.steady_ned, wind.still = self.saved


class Battery(Fault):
    """The pack's charge drops to ``pct`` at once (a weak cell)."""

    duration_s = None

    def __init__(self, pct):
        self.pct = pct

    def begin(self, now_s):
        super().begin(now_s)
        b = self.flight.world.vehicle.battery
        b.charge_as = b.capacity_as * self.pct / 100.0
