"""The fault matrix's injectors: each fault a lockstep flight can meet, entering it only through the hooks
of app/drivers/flight_hooks.py (the frames, the perception's results, the mission tick, or a wrapped link,
autopilot port or state method). app/faults/fault_cases.py tables them with the phases they are injected in.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from control.types import PoseNed, VelocityBodyFrd
from sitl.types import CommandReply, CommandResult, FlightMode
from sitl.physics.world import CameraFrame

from app.links.links import LinkTimeout

# A fault that stops new perception results is seen once none came for the mission's abort.frame_gap_s
# (0.5 s: shorter gaps are a CNN's ordinary jitter), after the last good one arrived (camera and
# perception latency, 0.25 s at most here).
NO_NEW_RESULT_SEEN_S = 0.5 + 0.25


class Fault:
    """One injected fault; app/faults/fault_flight.py calls ``begin`` / ``end`` and, while active, the hooks."""

    duration_s: float | None = None
    seen_after_s: float | None = 0.0
    watch_s: float = 3.0  # after the fault clears (or begins, if it never does): flown on before "resumed"
    trigger_delay_s: float | None = None  # None: the phase's own delay (app/faults/fault_flight.py)
    active = False

    def attach(self, flight) -> None:
        self.flight = flight

    @property
    def pending(self) -> bool:
        """Still acting after it cleared (a hung step that has yet to return)."""
        return False

    def begin(self, now_s: float) -> None:
        self.active = True

    def end(self, now_s: float) -> None:
        self.active = False

    def frames(self, now_s, frames):
        return frames

    def perceived(self, now_s, results):
        return results

    def tick(self, now_s, step, tick_input):
        return step(tick_input)


# --- video -------------------------------------------------------------------------------------


class VideoFreeze(Fault):
    """The stream repeats its last frame (new stamps and indices, the same picture)."""

    seen_after_s = NO_NEW_RESULT_SEEN_S  # repeats are not perceived (app/drivers/frame_guard.py)

    def __init__(self, duration_s):
        self.duration_s, self.frozen = duration_s, None

    def frames(self, now_s, frames):
        out = []
        for f in frames:
            self.frozen = self.frozen or f
            out.append(CameraFrame(f.index, f.stamp_s, self.frozen.rgb, self.frozen.T_world_cam))
        self.flight.truth.observe(out)  # the oracle labels what the picture shows
        return out

    def end(self, now_s):
        super().end(now_s)
        self.frozen = None


class VideoStop(Fault):
    """No frame arrives for ``duration_s``."""

    seen_after_s = NO_NEW_RESULT_SEEN_S

    def __init__(self, duration_s):
        self.duration_s = duration_s

    def frames(self, now_s, frames):
        return []


# --- perception --------------------------------------------------------------------------------


def _with(results, change):
    return [(a, change(d), f) for a, d, f in results]


class KeypointsNan(Fault):
    """Every keypoint NaN (confidences kept): a perception bug."""

    duration_s = 2.0
    seen_after_s = NO_NEW_RESULT_SEEN_S  # withheld whole (app/drivers/mission_tick.py implausible)

    def perceived(self, now_s, results):
        return _with(results, lambda d: dataclasses.replace(d, keypoints_px=np.full_like(d.keypoints_px, np.nan)))


class KeypointsOutside(Fault):
    """Every keypoint far outside the image, confidently."""

    duration_s = 2.0
    seen_after_s = NO_NEW_RESULT_SEEN_S  # withheld whole (app/drivers/mission_tick.py implausible)

    def perceived(self, now_s, results):
        def far(d):
            w, h = d.image_size
            uv = np.tile([[-5.0 * w, 7.0 * h]], (len(d.keypoints_px), 1))
            return dataclasses.replace(d, keypoints_px=uv, keypoint_conf=np.ones_like(d.keypoint_conf))
        return _with(results, far)


class NoCar(Fault):
    """The perception sees no car at all."""

    duration_s = 3.0
    seen_after_s = 0.25  # the first empty result reaches the mission after the camera's and perception's latency

    def perceived(self, now_s, results):
        return _with(results, lambda d: dataclasses.replace(
            d, instance_labels=np.zeros_like(d.instance_labels), keypoint_conf=np.zeros_like(d.keypoint_conf),
            car_box_px=None, instance_conf={}))


class WrongPart(Fault):
    """A wheel's mask confidently labelled as the part the mission wants (the part's own mask gone)."""

    duration_s = 8.0
    seen_after_s = None  # nothing says it is wrong
    watch_s = 6.0

    def perceived(self, now_s, results):
        m = self.flight.mission
        cat = m.plan.category
        part = m.part or next(p.name for s in m.plan.sides for p in s.parts)
        target = cat.instance_id(part)
        wheels = [cat.instance_id(n) for n in cat.instance_names if n.startswith("wheel")]

        def relabel(d):
            labels = d.instance_labels.copy()
            counts = [(int(np.sum(labels == w)), w) for w in wheels]
            n, wheel = max(counts)
            labels[labels == target] = 1  # body
            if n:
                labels[labels == wheel] = target
            return dataclasses.replace(d, instance_labels=labels,
                                       instance_conf={**d.instance_conf, part: 1.0})
        return _with(results, relabel)


# --- the mission step --------------------------------------------------------------------------


class StateRaises(Fault):
    """The current state's tick raises (a bug inside a state)."""

    duration_s = None

    def begin(self, now_s):
        super().begin(now_s)
        m = self.flight.mission
        name = f"tick_{m.state.lower()}"

        def raising(obs):
            raise RuntimeError(f"injected fault in {name}")
        setattr(m, name, raising)


class StepHangs(Fault):
    """One mission step does not return for ``duration_s`` (simulated time runs on; its command is
    withheld, so the stream's watchdog ages the last one). It then returns, late, as in real time."""

    def __init__(self, duration_s):
        self.duration_s, self.held = duration_s, None

    @property
    def pending(self) -> bool:
        return self.held is not None

    def tick(self, now_s, step, tick_input):
        if self.active:
            self.held = self.held or tick_input
            return None
        held, self.held = self.held, None  # the hung step returns now, with what it was given
        return step(held)


class CommandBreach(Fault):
    """The mission commands full speed at the car (``toward`` +1) or away from it (-1), the safety
    filter's test: clearance, or the geofence (a 6 m fence for this case, app/faults/faults.py)."""

    seen_after_s = None  # the filter, not the mission, must stop it

    def __init__(self, toward: float, duration_s: float):
        self.toward, self.duration_s = toward, duration_s

    def tick(self, now_s, step, tick_input):
        f = self.flight
        m = f.mission
        original = m.step

        def breaching(obs):
            out = original(obs)
            if out.command is None:
                return out
            p = obs.pose
            car = car_in_odometry(f)
            bearing = math.atan2(car[1] - p.east_m, car[0] - p.north_m) - p.yaw_rad
            speed = f.mission.cfg.speeds.max_xy_m_s * self.toward
            cmd = VelocityBodyFrd(speed * math.cos(bearing), speed * math.sin(bearing), 0.0, 0.0)
            return dataclasses.replace(out, command=cmd)
        m.step = breaching
        try:
            return step(tick_input)
        finally:
            del m.step


def car_in_odometry(flight) -> np.ndarray:
    """The car's centre (the world's origin) in the odometry's frame, from the true and estimated poses."""
    est = flight.world.vehicle.odometry.last
    truth = flight.world.vehicle.truth()
    return np.asarray(est.position_m[:2]) - np.asarray(truth.position_m[:2])


# --- the vehicle ---------------------------------------------------------------------------------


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
