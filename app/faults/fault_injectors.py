"""The fault matrix's injectors: each fault a lockstep flight can meet, entering it only through the hooks
of app/drivers/flight_hooks.py (the frames, the perception's results, the mission tick, or a wrapped link,
autopilot port or state method). app/faults/fault_cases.py tables them with the phases they are injected in.
This module: the base class and the video, perception and mission-step faults; the vehicle's are in
app/faults/vehicle_faults.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from control.types import VelocityBodyFrd
from sitl.physics.world import CameraFrame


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
