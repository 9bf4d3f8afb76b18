"""One mission tick, the same for every driver: observation -> mission step -> safety filter -> log.

The lockstep runner (app/drivers/lockstep.py), the real-time runner (app/drivers/runner.py) and the tests that fly
the simulator all call :meth:`TickCore.step` with a :class:`TickInput` (the clock's time, the link's
telemetry, the newest detections and the odometry at their capture time). What differs between
them is only what surrounds it: the clock, the ``VehicleLink``, where frames come from, and how
the action and the command reach the autopilot.

:meth:`TickCore.step` does no I/O: it returns a :class:`TickResult` with the filtered command, the
one-shot action, the run-log events and the ``ticks.jsonl`` line, and the captures the mission
asked for; the driver writes them and sends the command through its setpoint streamer. So the
real-time runner can run the whole step on its mission thread (a hung or slow step never stalls
the setpoint stream), and the lockstep runner, which every evaluation figure comes from, runs the
very same computation.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from control.hull import ConvexHullDistance
from control.range_height import RangeHeight
from control.safety import SafetyFilter, SafetyReason
from control.types import PoseNed, VelocityBodyFrd
from mission.observation import Action, MissionOutput, Observation

from app.drivers.mission_tick import HullLog, ReasonLog, build_observation, implausible, safe_command, tick_record
from app.links.telemetry import VehicleTelemetry

TICK_HZ = 20.0  # the mission's rate, in every driver
KEEP_FRAMES = 45  # recent frames (and their detections) a driver keeps for captures: 1.5 s at 30 Hz


@dataclass(frozen=True)
class TickInput:
    """What a driver gives one tick. ``t_s``: the driver's clock (simulation or run seconds);
    ``detections``: the newest perception result due for the mission (stamps on the same clock),
    ``pose_at_capture``: the odometry at its capture time (None withholds the detections);
    ``dt_s``: the time since the previous tick; ``truth_ned`` / ``clearance_m``: the simulator's
    truth for the log (None on a real drone)."""

    t_s: float
    tel: VehicleTelemetry
    detections: object | None
    pose_at_capture: PoseNed | None
    dt_s: float
    operator_abort: bool = False
    truth_ned: PoseNed | None = None
    clearance_m: float | None = None


@dataclass(frozen=True)
class CaptureRequest:
    """The mission converged on ``part`` in frame ``frame_index``: the driver saves that frame.
    ``area_pct`` / ``centroid_offset``: the mission's own measurement of the mask it converged on
    (percent of the image; fraction of the half-image)."""

    t_s: float
    part: str
    frame_index: int | None
    area_pct: float | None
    centroid_offset: float | None


@dataclass(frozen=True)
class TickResult:
    obs: Observation
    out: MissionOutput
    command: VelocityBodyFrd | None  # after the safety filter; None: the mission does not command
    reasons: list[SafetyReason]
    height_m: float | None  # the rangefinder's height above home the altitude floor used
    events: list[dict] = field(default_factory=list)  # run-log events of this tick, in order
    tick: dict = field(default_factory=dict)  # the ticks.jsonl line
    captures: list[CaptureRequest] = field(default_factory=list)

    @property
    def action(self) -> Action:
        return self.out.action


class TickCore:
    """The mission, its safety filter and the state one tick carries to the next (home, the
    rangefinder's height, the hull built for the filter, which limits and hull were last logged,
    time per state).

    Home (the altitude band's reference) is the first known odometry height: a drive starts with
    the drone at rest where it took off from."""

    def __init__(self, mission, safety: SafetyFilter):
        self.mission, self.safety = mission, safety
        self.home_down_m: float | None = None
        self.range_height = RangeHeight()
        self.reasons = ReasonLog()
        self.hulls = HullLog()
        self._hull_key: tuple | None = None
        self._hull: ConvexHullDistance | None = None
        self.time_per_state_s: dict[str, float] = collections.defaultdict(float)
        self.min_clearance_m = math.inf
        self.last: TickResult | None = None
        self.rejecting: str | None = None  # why the perception's results are withheld now

    def step(self, t: TickInput) -> TickResult:
        detections, rejected = t.detections, None
        if detections is not None and (rejected := implausible(detections)) is not None:
            detections = None  # never given to the mission (app/drivers/mission_tick.py implausible)
        obs = build_observation(t.t_s, t.tel, detections, t.pose_at_capture, t.operator_abort)
        out = self.mission.step(obs)
        if self.last is not None:  # the time since the previous tick was spent in the state it left
            self.time_per_state_s[self.last.out.state] += t.dt_s
        tel = t.tel
        if self.home_down_m is None and math.isfinite(tel.pose.down_m):
            self.home_down_m = tel.pose.down_m
        height = self.range_height.update(tel.fresh_range_m, at_rest=tel.landed and not tel.armed)
        ahead = tel.fresh_range_forward_m
        hull = None if out.hull_world_m is None else self._hull_of(out.hull_world_m)
        cmd, reasons = safe_command(self.safety, out.command, tel.pose, hull, max(t.dt_s, 1e-3), self.home_down_m or 0.0,
                                    height, ahead, tel.velocity_ned_m_s)
        events = [{"t_s": e.time_s, "source": "mission", **e.as_dict()} for e in out.events]
        if rejected != self.rejecting:
            self.rejecting = rejected
            events.append({"t_s": t.t_s, "kind": "perception_rejected" if rejected else "perception_accepted",
                           "source": "runner", **({"reason": rejected} if rejected else {})})
        hull_event = self.hulls.update(t.t_s, out)
        if hull_event is not None:
            events.append({**hull_event, "source": "mission"})
        safety_event = self.reasons.update(t.t_s, reasons)
        if safety_event is not None:
            events.append({**safety_event, "source": "runner"})
        if t.clearance_m is not None:
            self.min_clearance_m = min(self.min_clearance_m, t.clearance_m)
        captures = [CaptureRequest(e.time_s, e.part, e.data.get("frame_index"), e.data.get("area_pct"),
                                   None if e.data.get("centroid_offset_pct") is None
                                   else e.data["centroid_offset_pct"] / 100.0)
                    for e in out.events if e.kind == "part_captured"]
        record = tick_record(t.t_s, out, tel.pose, cmd, reasons, t.truth_ned, t.clearance_m, obs, height, ahead,
                             tel, t.dt_s)
        self.last = TickResult(obs, out, cmd, reasons, height, events, record, captures)
        return self.last

    def _hull_of(self, hull_world_m) -> ConvexHullDistance:
        """The filter's hull, rebuilt only when the mission's estimate changes (it changes at an induction)."""
        pts = np.asarray(hull_world_m, dtype=float)
        key = (pts.shape, pts.tobytes())
        if key != self._hull_key:
            self._hull_key, self._hull = key, ConvexHullDistance(pts)
        return self._hull

