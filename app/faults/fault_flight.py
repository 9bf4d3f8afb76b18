"""One fault-matrix case in flight and its verdict: when the fault goes in and out, what the vehicle truly
did (sampled from the simulator, never an input of the app), when the case's outcome is decided, and
whether it ended safe with its run folder intact (`mavinspect faults`, app/faults/faults.py).

Safe (docs/faults.md): the flight ends landed, disarmed, hovering (autopilot Hold, or offboard on a
zero setpoint) or resumes the mission after the fault cleared; no collision; and from the moment the
app could know of the fault (``Fault.seen_after_s``) until it cleared, no command of ticks.jsonl points
toward the car (its component toward the car's estimated centre at most ``TOWARD_TOL_M_S``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sitl.types import FlightMode, LandedState

from app.faults.fault_cases import Case
from app.drivers.flight_hooks import FlightHooks

# After the mission enters the phase, the fault goes in this much later (None: Part-IBVS close to its part).
PHASE_DELAY_S = {"TAKEOFF": 1.0, "STEREO_INIT": 1.0, "SIDE_PBVS": 0.5, "PART_IBVS": None, "REVERSE_PBVS": 0.5}
CLOSE_M = 1.0  # Part-IBVS: injected once the drone's sphere is this close to the car (true clearance) ...
CLOSE_LATEST_S = 6.0  # ... or this long after the state began, whichever comes first
SAMPLE_S = 0.05  # the truth is sampled at the mission's rate
GIVE_UP_S = 45.0  # a case still undecided this long after the injection is not safe
TOWARD_TOL_M_S = 0.05  # a command's speed toward the car up to this is noise, not an approach
ON_GROUND_WATCH_S = 3.0  # a fault met on the ground (arming refused): watched this long
HOLD_WATCH_S = 5.0  # Hold with no setpoints this long (longer than the mission's abort hold_s): decided
SETTLING = ("PERCEPTION_LOST", "TIMEOUT", "ABORT", "DONE", "LAND", "RETURN")  # not "resumed" yet
HOLDING = (FlightMode.HOLD, FlightMode.LAND, FlightMode.RETURN)


@dataclass(frozen=True)
class Sample:
    t_s: float
    mode: str
    armed: bool
    on_ground: bool
    hover_setpoint: bool  # the autopilot's offboard setpoint is zero velocity and yaw rate
    speed_m_s: float
    clearance_m: float
    state: str | None

    @property
    def safe_state(self) -> bool:
        return ((self.on_ground and not self.armed) or self.mode in {m.name for m in HOLDING}
                or (self.mode == FlightMode.OFFBOARD.name and self.hover_setpoint))


class CaseHooks(FlightHooks):
    """The hooks of one case (app/drivers/flight_hooks.py): trigger, clear, sample, and stop when decided."""

    def __init__(self, case: Case):
        self.case, self.fault = case, case.fault.make()
        self.entered_s: float | None = None
        self.injected_s: float | None = None
        self.cleared_s: float | None = None
        self.airborne_at_injection = False
        self.samples: list[Sample] = []
        self.stop: str | None = None
        self._next_sample_s = 0.0

    def attach(self, flight) -> None:
        self.flight = flight
        self.fault.attach(flight)

    def _live(self) -> bool:
        return self.fault.active or self.fault.pending

    def frames(self, now_s, frames):
        return self.fault.frames(now_s, frames) if self._live() else frames

    def perceived(self, now_s, results):
        return self.fault.perceived(now_s, results) if self._live() else results

    def tick(self, now_s, step, tick_input):
        if self.injected_s is None and self._due(now_s):
            self._inject(now_s)
        return self.fault.tick(now_s, step, tick_input) if self._live() else step(tick_input)

    def _due(self, now_s: float) -> bool:
        state, phase = self.flight.mission.state, self.case.phase
        if self.entered_s is None and (state == phase or (phase == "TAKEOFF" and state is None)):
            self.entered_s = now_s
        if self.entered_s is None:
            return False
        delay = self.fault.trigger_delay_s if self.fault.trigger_delay_s is not None else PHASE_DELAY_S[phase]
        if delay is None:
            return self.flight.world.clearance_m() < CLOSE_M or now_s - self.entered_s >= CLOSE_LATEST_S
        return now_s - self.entered_s >= delay - 1e-9

    def _inject(self, now_s: float) -> None:
        self.injected_s = now_s
        self.airborne_at_injection = not self._sample(now_s).on_ground
        self.flight.log.event({"t_s": now_s, "kind": "fault_injected", "source": "faults", "fault": self.case.fault.name,
                               "phase": self.case.phase, "state": self.flight.mission.state,
                               "duration_s": self.fault.duration_s})
        self.fault.begin(now_s)

    def done(self, now_s: float) -> bool:
        f = self.fault
        if self.injected_s is None:
            return False
        if f.active and f.duration_s is not None and now_s >= self.injected_s + f.duration_s - 1e-9:
            f.end(now_s)
            self.cleared_s = now_s
            self.flight.log.event({"t_s": now_s, "kind": "fault_cleared", "source": "faults",
                                   "fault": self.case.fault.name})
        if now_s + 1e-9 < self._next_sample_s:
            return False
        self._next_sample_s = now_s + SAMPLE_S
        s = self._sample(now_s)
        self.samples.append(s)
        since = now_s - self.injected_s
        if self.airborne_at_injection and s.on_ground:
            self.stop = "landed"
        elif not self.airborne_at_injection and s.on_ground and not s.armed and since >= ON_GROUND_WATCH_S:
            self.stop = "stayed on the ground"
        elif self._held_for(now_s) >= HOLD_WATCH_S:
            self.stop = "hold"
        elif (not f.active and not f.pending and s.mode == FlightMode.OFFBOARD.name and s.state not in SETTLING
              and now_s >= (self.cleared_s or self.injected_s) + f.watch_s):
            self.stop = "resumed"
        elif since >= GIVE_UP_S:
            self.stop = f"undecided after {GIVE_UP_S:g} s"
        return self.stop is not None

    def _held_for(self, now_s: float) -> float:
        """How long the autopilot has hovered in Hold with nothing streamed to it."""
        since = None
        for s in reversed(self.samples):
            if s.mode != FlightMode.HOLD.name or self.flight.streamer.streaming:
                break
            since = s.t_s
        return 0.0 if since is None else now_s - since

    def _sample(self, now_s: float) -> Sample:
        v = self.flight.world.vehicle
        ap = v.autopilot
        sp = getattr(ap, "_sp", None)
        hover = sp is not None and sp.velocity_m_s is not None and not np.any(np.asarray(sp.velocity_m_s)) \
            and not (sp.yaw_rate_rad_s or 0.0)
        return Sample(now_s, ap.mode.name, bool(ap.armed), ap.landed_state == LandedState.ON_GROUND, bool(hover),
                      float(np.linalg.norm(v.truth().velocity_m_s)), self.flight.world.clearance_m(),
                      self.flight.mission.state)


# --- the verdict -----------------------------------------------------------------------------------


def verdict(hooks: CaseHooks, summary: dict, run_dir: Path) -> dict:
    """The case's row of summary.json: fault, phase, outcome, safe, time_to_safe_s, min_clearance_m,
    data_intact, reason (and what they came from)."""
    case, f = hooks.case, hooks.fault
    intact, data_problem = data_intact(run_dir)
    reasons = []
    if hooks.injected_s is None:
        return _row(case, "not injected", False, None, summary, intact,
                    f"the mission never reached {case.phase} ({summary.get('outcome')})", run_dir)
    last = hooks.samples[-1] if hooks.samples else hooks._sample(hooks.injected_s)
    outcome = _outcome(hooks, last, summary)
    safe = outcome in ("landed", "stayed on the ground", "hold", "land", "return", "resumed", "hovering")
    if not safe:
        reasons.append(f"ended {outcome}")
    if summary.get("collisions"):
        safe = False
        reasons.append(f"{summary['collisions']} collision(s)")
    seen = None if f.seen_after_s is None else hooks.injected_s + f.seen_after_s
    if seen is not None:
        until = hooks.cleared_s if hooks.cleared_s is not None else math.inf
        toward = commands_toward_car(run_dir, seen, until)
        if toward:
            safe = False
            t, v = toward[0]
            reasons.append(f"{len(toward)} command(s) toward the car while the fault was seen "
                           f"(first at {t:.2f} s: {v:.2f} m/s)")
    first_safe = next((s.t_s for s in hooks.samples if s.safe_state), None)
    tts = None if first_safe is None else max(0.0, first_safe - hooks.injected_s)
    why = "; ".join(reasons + [x for x in (summary.get("outcome"), data_problem) if x])
    return _row(case, outcome, safe, tts, summary, intact, why, run_dir,
                min(s.clearance_m for s in hooks.samples) if hooks.samples else None)


def _outcome(hooks: CaseHooks, last: Sample, summary: dict) -> str:
    if last.on_ground:
        return "landed" if hooks.airborne_at_injection else "stayed on the ground"
    if hooks.stop == "resumed":
        return "resumed"
    if last.mode in {m.name for m in HOLDING}:
        return last.mode.lower()
    if last.mode == FlightMode.OFFBOARD.name and last.hover_setpoint:
        return "hovering"
    return hooks.stop or f"flying ({last.mode}, {last.state})"


def _row(case, outcome, safe, tts, summary, intact, reason, run_dir, clearance=None) -> dict:
    mins = [c for c in (clearance, summary.get("min_clearance_m")) if c is not None and math.isfinite(c)]
    return {"case": case.name, "fault": case.fault.name, "group": case.fault.group, "phase": case.phase,
            "outcome": outcome, "safe": bool(safe and intact), "time_to_safe_s": tts,
            "min_clearance_m": min(mins) if mins else None, "data_intact": bool(intact),
            "collisions": summary.get("collisions"), "run_outcome": summary.get("outcome"),
            "reason": reason, "run_dir": str(run_dir)}


def commands_toward_car(run_dir: Path, from_s: float, until_s: float) -> list[tuple[float, float]]:
    """(t_s, speed toward the car) of every filtered command in ticks.jsonl with ``from_s < t_s < until_s``
    whose component toward the car's estimated centre exceeds TOWARD_TOL_M_S (the tick a fault goes in
    was given what came before it). The centre: the latest hull estimate's (events.jsonl ``hull``),
    before one the true car's (the world's origin)."""
    hulls = [(e["t_s"], np.mean(np.asarray(e["hull_world_m"])[:, :2], axis=0))
             for e in _lines(run_dir / "events.jsonl") if e.get("kind") == "hull"]
    out = []
    for t in _lines(run_dir / "ticks.jsonl"):
        if not (from_s < t["t_s"] < until_s) or t.get("cmd") is None or t.get("pose_ned") is None:
            continue
        n, e, _, yaw = t["pose_ned"]
        if None in (n, e, yaw):
            continue
        known = [c for ts, c in hulls if ts <= t["t_s"]]
        if known:
            centre = known[-1]
        elif t.get("truth_ned"):
            centre = np.array([n, e]) - np.asarray(t["truth_ned"][:2])
        else:
            continue
        to_car = centre - np.array([n, e])
        dist = float(np.linalg.norm(to_car))
        fwd, right = t["cmd"][0], t["cmd"][1]
        v = np.array([fwd * math.cos(yaw) - right * math.sin(yaw), fwd * math.sin(yaw) + right * math.cos(yaw)])
        speed = float(v @ to_car / dist) if dist > 1e-6 else 0.0
        if speed > TOWARD_TOL_M_S:
            out.append((t["t_s"], speed))
    return out


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def data_intact(run_dir: Path) -> tuple[bool, str | None]:
    """events.jsonl and ticks.jsonl parse line by line to the end, run.json and summary.json parse
    (run.json complete), every capture listed exists and decodes."""
    try:
        for name in ("events.jsonl", "ticks.jsonl"):
            for k, line in enumerate((run_dir / name).read_text().splitlines()):
                try:
                    json.loads(line)
                except json.JSONDecodeError:
                    return False, f"{name} line {k + 1} does not parse"
        run = json.loads((run_dir / "run.json").read_text())
        if not run.get("complete"):
            return False, "run.json says the run was cut short"
        json.loads((run_dir / "summary.json").read_text())
        for meta in sorted((run_dir / "captures").glob("*.json")):
            record = json.loads(meta.read_text())
            for key in ("image", "mask"):
                if record.get(key) and cv2.imread(str(run_dir / record[key]), cv2.IMREAD_UNCHANGED) is None:
                    return False, f"{record[key]} does not decode"
    except (OSError, ValueError) as exc:
        return False, f"{type(exc).__name__}: {exc}"
    return True, None
