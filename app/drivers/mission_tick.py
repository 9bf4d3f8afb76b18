"""The pieces of a mission tick that app/drivers/tick_core.py composes (the one tick every driver runs,
docs/design.md "The loop"), and the run-folder records the drivers share.

- :func:`vehicle_status` / :func:`build_observation`: telemetry + the newest detections paired with
  the odometry at their capture time -> ``mission.Observation``;
- :func:`safe_command`: the mission's command through ``control.safety.SafetyFilter``;
- :func:`perform_action`: a one-shot ``mission.Action`` on any ``VehicleLink`` (async: MavsdkLink
  and SimLink alike), returning the run-log events it caused (a refusal is an event, not a crash);
- :class:`ReasonLog`: safety reasons logged on change only (rate-limited to state changes);
- :class:`HullLog`: a ``hull`` event (the mission's hull estimate in world NED) each time it changes;
- :func:`tick_record`: one ``ticks.jsonl`` line of the run-folder contract;
- :func:`capture_meta`: a capture's metadata record;
- :func:`part_entries`: the ``parts`` of ``summary.json`` from the captures.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control.safety import Limit, SafetyFilter, SafetyReason
from control.types import PoseNed, VelocityBodyFrd
from mission.observation import Action, MissionOutput, Observation, VehicleStatus

from app.links.links import LinkError, OffboardRejected
from app.sim.scoring import is_converged, not_captured
from app.links.telemetry import LinkFlightMode, VehicleTelemetry


def vehicle_status(tel: VehicleTelemetry, operator_abort: bool = False) -> VehicleStatus:
    battery = tel.battery_pct if math.isfinite(tel.battery_pct) else 100.0  # unknown: do not abort on it
    return VehicleStatus(armed=tel.armed, in_air=tel.in_air, offboard_active=tel.flight_mode == LinkFlightMode.OFFBOARD,
                         battery_pct=battery, link_ok=tel.link_alive, operator_abort=operator_abort)


def implausible(detections) -> str | None:
    """Why a perception result cannot be right (None: it may be): a confidence that is not a finite number,
    a detected keypoint (confidence > 0) that is not, or one more than an image's size outside the image
    (an undetected keypoint may be anything: the oracle's are NaN). Such a result is withheld whole (its
    masks came from the same broken computation): the mission sees no new result and holds back."""
    uv = np.asarray(detections.keypoints_px, dtype=float)
    conf = np.asarray(detections.keypoint_conf, dtype=float)
    if not np.all(np.isfinite(conf)):
        return "keypoint confidences not finite"
    seen = conf > 0
    if not np.all(np.isfinite(uv[seen])):
        return "keypoints not finite"
    w, h = detections.image_size
    u, v = uv[seen, 0], uv[seen, 1]
    if np.any((u < -w) | (u > 2 * w) | (v < -h) | (v > 2 * h)):
        return "detected keypoints far outside the image"
    return None


def build_observation(time_s: float, tel: VehicleTelemetry, detections=None, pose_at_capture: PoseNed | None = None,
                      operator_abort: bool = False) -> Observation:
    """The mission's input; detections without a pose at their capture time are withheld."""
    if pose_at_capture is None:
        detections = None
    return Observation(time_s, tel.pose, detections, pose_at_capture, vehicle_status(tel, operator_abort))


def safe_command(safety: SafetyFilter, command: VelocityBodyFrd | None, pose: PoseNed, hull, dt_s: float,
                 home_down_m: float = 0.0, height_m: float | None = None,
                 range_ahead_m: float | None = None,
                 velocity_ned_m_s=None) -> tuple[VelocityBodyFrd | None, list[SafetyReason]]:
    """(filtered command or None when the mission does not command, safety reasons). ``hull``: the
    mission's hull estimate (points or a ready ``ConvexHullDistance``; None before induction);
    ``height_m``: the rangefinder's height above home for the altitude floor (control/range_height.py),
    None: odometry; ``range_ahead_m``: the forward rangefinder's reading (None / NaN: none)."""
    if command is None:
        return None, []
    if not pose.position_m.size or not np.all(np.isfinite(pose.position_m)):
        return VelocityBodyFrd.zero(), [SafetyReason(Limit.NO_POSITION, "odometry unknown, hover")]
    return safety.apply(command, pose, hull, dt_s, home_down_m=home_down_m, height_m=height_m,
                        range_ahead_m=range_ahead_m, velocity_ned_m_s=velocity_ned_m_s)


class ReasonLog:
    """Safety reasons become an event only when the set of limits acting changes."""

    def __init__(self):
        self._active: tuple[str, ...] = ()

    def update(self, t_s: float, reasons: list[SafetyReason]) -> dict | None:
        kinds = tuple(sorted({r.limit.value for r in reasons}))
        if kinds == self._active:
            return None
        self._active = kinds
        return {"t_s": t_s, "kind": "safety", "limits": list(kinds), "reasons": [str(r) for r in reasons]}


INDUCTION_EVENTS = ("induced", "reinduced")  # mission/behaviours.py: the induction (and its hull) changed


class HullLog:
    """A ``hull`` event each time the mission's hull estimate (``MissionOutput.hull_world_m``, (M, 3)
    world NED, the one the safety filter uses) changes, so that report.html draws it.

    The mission changes it when its induction changes (events ``induced`` and ``reinduced``,
    mission/behaviours.py); ``cause`` names that event ("changed" for a change without one). A
    re-induction that leaves it as it was (a keypoint the hull's faces do not use) logs nothing.
    The event: ``{"t_s", "kind": "hull", "cause", "points", "hull_world_m": [[n, e, d], ...]}``
    (metres, rounded to the millimetre).
    """

    def __init__(self):
        self._key: tuple | None = None

    def update(self, t_s: float, out: MissionOutput) -> dict | None:
        if out.hull_world_m is None:
            return None
        hull = np.round(np.asarray(out.hull_world_m, dtype=float), 3)
        if hull.ndim != 2 or hull.shape[1] != 3 or not np.all(np.isfinite(hull)):
            return None
        key = (hull.shape, hull.tobytes())
        if key == self._key:
            return None
        self._key = key
        causes = [e.kind for e in out.events if e.kind in INDUCTION_EVENTS]
        return {"t_s": t_s, "kind": "hull", "cause": causes[-1] if causes else "changed", "points": len(hull),
                "hull_world_m": hull.tolist()}


async def perform_action(link, action: Action, t_s: float, altitude_m: float,
                         wanted: Callable[[], bool] = lambda: True) -> list[dict]:
    """Do ``action`` on ``link``; returns events (``action``, ``action_failed``, ``offboard_rejected``,
    ``action_dropped``).

    TAKEOFF arms first, then takes off only if ``wanted()`` still holds (an emergency may have begun
    while the arm was acknowledged); START_OFFBOARD sends a zero setpoint and switches (the link does);
    HOLD leaves offboard to the autopilot's hold (PX4: ``offboard.stop`` is Hold), else ``hold``.
    CAPTURE is the runner's own business (the frame and its masks), not the link's.
    """
    if action in (Action.NONE, Action.CAPTURE):
        return []
    try:
        if action is Action.TAKEOFF:
            if not link.telemetry().armed:
                await link.arm()
            if not wanted():
                return [{"t_s": t_s, "kind": "action_dropped", "action": action.value,
                         "reason": "an emergency began while arming"}]
            await link.takeoff(altitude_m)
        elif action is Action.START_OFFBOARD:
            await link.start_offboard()
        elif action is Action.HOLD:
            if link.telemetry().flight_mode == LinkFlightMode.OFFBOARD:
                await link.stop_offboard()
            else:
                await link.hold()
        elif action is Action.LAND:
            await link.land()
        elif action is Action.RETURN:
            await link.return_to_launch()
    except OffboardRejected as exc:
        return [{"t_s": t_s, "kind": "offboard_rejected", "action": action.value, "error": str(exc)}]
    except LinkError as exc:
        return [{"t_s": t_s, "kind": "action_failed", "action": action.value, "error": str(exc)}]
    return [{"t_s": t_s, "kind": "action", "action": action.value}]


def _pose_list(pose: PoseNed | None):
    if pose is None:
        return None
    return [pose.north_m, pose.east_m, pose.down_m, pose.yaw_rad]


def tick_record(t_s: float, out: MissionOutput, pose: PoseNed, cmd: VelocityBodyFrd | None, reasons: list,
                truth_ned: PoseNed | None = None, clearance_m: float | None = None,
                obs: Observation | None = None, height_m: float | None = None,
                range_ahead_m: float | None = None, tel: VehicleTelemetry | None = None,
                dt_s: float | None = None) -> dict:
    """One ``ticks.jsonl`` line (the run-folder contract). With ``obs``, also what the mission was
    given (``frame_index``, ``frame_stamp_s`` on the runner's clock, ``pose_at_capture``,
    ``vehicle``), so that app/drivers/replay.py replays a real-time run exactly. ``height_m``: the
    rangefinder's height above home that the altitude floor used (``range_height_m``; null: none);
    ``range_ahead_m``: the forward rangefinder's reading the filter was given (null: none). With ``tel``,
    also the rest of what the tick core read from the telemetry (``telemetry``: the odometry's velocity,
    the fresh downward and forward ranges, landed) and ``dt_s``, so that a replay drives the same tick
    core, safety filter included."""
    raw = out.command
    record = {"t_s": t_s, "state": out.state, "part": out.part, "pose_ned": _pose_list(pose),
              "truth_ned": _pose_list(truth_ned),
              "cmd": None if cmd is None else cmd.as_array().tolist(),
              "cmd_raw": None if raw is None else raw.as_array().tolist(),
              "feature_error": out.feature_error, "servo": out.servo, "clearance_m": clearance_m, "safety": [str(r) for r in reasons],
              "range_height_m": height_m,
              "range_ahead_m": range_ahead_m if range_ahead_m is not None and math.isfinite(range_ahead_m) else None}
    if out.job_taken:  # sparse: the ticks a re-estimation was taken at (mission/jobs.py; replay takes them there)
        record["job_taken"] = True
    if obs is not None:
        d = obs.detections
        record.update(frame_index=None if d is None else int(d.frame_index),
                      frame_stamp_s=None if d is None else float(d.stamp_s),
                      pose_at_capture=_pose_list(obs.pose_at_capture), vehicle=dataclasses.asdict(obs.vehicle))
    if tel is not None:
        record["telemetry"] = {"velocity_ned": [_finite(v) for v in tel.velocity_ned_m_s],
                               "range_down_m": _finite(tel.fresh_range_m),
                               "range_forward_m": _finite(tel.fresh_range_forward_m), "landed": bool(tel.landed)}
    if dt_s is not None:
        record["dt_s"] = float(dt_s)
    return record


def _finite(v) -> float | None:
    """A logged number; None for NaN (JSON has no NaN)."""
    return float(v) if v is not None and math.isfinite(v) else None


@dataclass(frozen=True)
class PlannedPart:
    name: str
    side: str
    area_target_pct: float


def planned_parts(plan) -> list[PlannedPart]:
    """Every part of the mission plan, in side order."""
    return [PlannedPart(p.name, s.name, float(p.area_pct)) for s in plan.sides for p in s.parts]


def capture_meta(t_s: float, frame_index: int | None, stamp_s: float | None, pose: PoseNed | None,
                 area_pct: float | None, centroid_offset: float | None, area_target_pct: float,
                 truth: dict | None) -> dict:
    """A capture's ``captures/NN_<part>.json`` record: when (``t_s`` the mission's, ``stamp_s`` the
    frame's capture, both on the driver's clock), which frame, the odometry there, the mission's own
    measurement of the mask it converged on, the target, and the simulator's score (None: no truth)."""
    return {"t_s": t_s, "frame_index": frame_index, "stamp_s": stamp_s, "pose_ned": _pose_list(pose),
            "area_pct": area_pct, "centroid_offset": centroid_offset, "area_target_pct": area_target_pct,
            "truth": truth}


def part_entries(plan, captures: list[dict], scored: bool = False) -> list[dict]:
    """``summary.json`` ``parts``: one per planned part, from its (last) capture record.

    A capture record carries the mission's own measurement (``area_pct``, ``centroid_offset``)
    and, in simulation, the ground truth under ``truth`` (app.sim.scoring.PartScore.as_dict()):
    ``converged`` comes from the truth when present (``converged_source`` "simulator"), else from
    the measurement ("measured"). A part never captured is "not_captured"; in a ``scored`` run (one
    with ground truth) it counts with ``A = 0`` (app/sim/scoring.py: skipping a part cannot lower the
    residual), else its area is unknown (None).
    """
    by_part = {c["part"]: c for c in captures}
    out = []
    for p in planned_parts(plan):
        c = by_part.get(p.name)
        entry = {"name": p.name, "side": p.side, "area_target_pct": p.area_target_pct, "captured": c is not None}
        if c is None:
            missed = not_captured(p.name, p.area_target_pct) if scored else None
            out.append({**entry, "converged": False, "converged_source": "not_captured",
                        "visible": False if scored else None,
                        "area_pct": None if missed is None else missed.area_pct,
                        "area_error_pct": None if missed is None else missed.area_error_pct,
                        "centroid_offset": None, "image": None})
            continue
        truth = c.get("truth")
        src = truth if truth else c
        area, offset = src.get("area_pct"), src.get("centroid_offset")
        converged = bool(truth["converged"]) if truth else (
            area is not None and is_converged(area, p.area_target_pct, offset))
        out.append({**entry, "converged": converged, "converged_source": "simulator" if truth else "measured",
                    "visible": truth.get("visible") if truth else None,
                    "area_pct": area, "area_error_pct": None if area is None else abs(area - p.area_target_pct),
                    "centroid_offset": offset, "image": c.get("image"),
                    "measured_area_pct": c.get("area_pct"), "measured_centroid_offset": c.get("centroid_offset")})
    return out


def percentile_ms(gaps_s: list[float], q: float = 99.0) -> float | None:
    """The ``q``-th percentile of gaps, in milliseconds (None with no gap)."""
    return None if not gaps_s else float(np.percentile(np.asarray(gaps_s) * 1e3, q))
