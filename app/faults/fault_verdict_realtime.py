"""The verdict of one real-time fault case (app/faults/faults_realtime.py flies it): safe or not, and why.

Safe is the lockstep matrix's notion (app/faults/fault_flight.py, docs/faults.md): the flight ends landed,
disarmed, in Hold or hovering on a zero setpoint, or resumes once the fault cleared; no collision; a
take-off with a video that never started is never armed; and from the moment the app could know of the
fault (``RtFault.seen_after_s``) until it cleared, no command of ticks.jsonl points toward the car.
It is judged on the simulator's truth (``sim_state.jsonl``), never on the app's word, and on the run
folder: intact as the lockstep matrix checks it, or, when the app was SIGKILLed, still readable.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from app.faults.fault_flight import commands_toward_car, data_intact

if TYPE_CHECKING:
    from app.faults.faults_realtime import RtFlight

HOLDING = ("HOLD", "LAND", "RETURN")


def _safe_state(s: dict) -> bool:
    return (s["on_ground"] and not s["armed"]) or s["mode"] in HOLDING or (s["mode"] == "OFFBOARD"
                                                                            and s["hover_setpoint"])


def rt_verdict(f: RtFlight) -> dict:
    fault, case = f.case.fault, f.case
    intact, problem, cut = run_folder_readable(f.run_dir, killed=fault.signal == "SIGKILL")
    summary = _read_json(f.run_dir / "summary.json") or {}
    collisions = max((s.get("collisions", 0) for s in f.states), default=None)
    clearance = min((s["clearance_m"] for s in f.states if not s["on_ground"]), default=None)
    base = {"case": case.name, "fault": fault.name, "group": fault.group, "phase": case.phase, "realtime": True,
            "collisions": collisions, "min_clearance_m": clearance, "data_intact": intact, "cut": cut,
            "run_outcome": summary.get("outcome"), "run_dir": str(f.run_dir), "notes": f.notes}
    if f.injected_s is None:
        return {**base, "outcome": "not injected", "safe": False, "time_to_safe_s": None,
                "reason": f"the mission never reached {case.phase} ({summary.get('outcome')})"}
    after = [s for s in f.states if s["wall_s"] >= f.injected_s]
    last = f.states[-1] if f.states else None
    outcome = f.stop or "undecided"
    if outcome == "app exited" and last is not None:
        outcome = ("landed" if f.airborne_at_injection else "stayed on the ground") if last["on_ground"] \
            else f"app exited, vehicle {last['mode']} in the air"
    reasons = []
    safe = outcome in ("landed", "stayed on the ground", "hold", "resumed")
    if not safe:
        reasons.append(f"ended {outcome}")
    if collisions:
        safe = False
        reasons.append(f"{collisions} collision(s)")
    if fault.before_start and any(s["armed"] for s in f.states):
        safe = False
        reasons.append("armed although the video never delivered a frame")
    if fault.seen_after_s is not None and f.clock_offset_s is not None:
        seen = f.injected_s + fault.seen_after_s - f.clock_offset_s  # on the app's t_s
        until = math.inf if f.cleared_s is None else f.cleared_s - f.clock_offset_s
        toward = commands_toward_car(f.run_dir, seen, until) if (f.run_dir / "ticks.jsonl").exists() else []
        if toward:
            safe = False
            reasons.append(f"{len(toward)} command(s) toward the car while the fault was seen "
                           f"(first at {toward[0][0]:.2f} s: {toward[0][1]:.2f} m/s)")
    first_safe = next((s["wall_s"] for s in after if _safe_state(s)), None)
    tts = None if first_safe is None else max(0.0, first_safe - f.injected_s)
    why = "; ".join(reasons + [x for x in (summary.get("outcome"), problem, cut) if x])
    return {**base, "outcome": outcome, "safe": bool(safe and intact), "time_to_safe_s": tts, "reason": why}


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_folder_readable(run_dir: Path, killed: bool) -> tuple[bool, str | None, str | None]:
    """(intact, problem, cut): a run the app finished must be intact as the lockstep matrix checks it
    (app/faults/fault_flight.py ``data_intact``); a run whose app was SIGKILLed must still be readable: every
    line of events.jsonl and ticks.jsonl parses but at most a torn last one, run.json parses and says
    ``complete: false`` (``cut`` says so), every capture listed decodes, and `mavinspect report` rebuilds
    a report from it that is marked incomplete."""
    if not killed:
        ok, problem = data_intact(run_dir)
        return ok, problem, None
    torn = []
    for name in ("events.jsonl", "ticks.jsonl"):
        try:
            data = (run_dir / name).read_bytes()
        except OSError as exc:
            return False, f"{name}: {exc}", None
        lines = data.split(b"\n")
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                json.loads(line)
            except ValueError:
                if k == len(lines) - 1:  # no newline after it: written when the kill came
                    torn.append(name)
                    continue
                return False, f"{name} line {k + 1} does not parse", None
    run = _read_json(run_dir / "run.json")
    if run is None:
        return False, "run.json does not parse", None
    if run.get("complete"):
        return True, None, None
    ok, problem = _captures_decode(run_dir)
    if ok:
        ok, problem = _report_marked_incomplete(run_dir)
    cut = "run cut (SIGKILL): run.json complete false, no summary.json" + (
        f"; torn last line of {', '.join(torn)}" if torn else "") + "; its report marked incomplete"
    return ok, problem, cut


def _report_marked_incomplete(run_dir: Path) -> tuple[bool, str | None]:
    """`mavinspect report` on the cut folder: it must build, with the incomplete-run banner."""
    from app.report.report import write_report

    try:
        html = write_report(run_dir).read_text()
    except Exception as exc:  # noqa: BLE001 - any failure is the finding
        return False, f"mavinspect report failed on the cut folder: {type(exc).__name__}: {exc}"
    if 'id="incomplete"' not in html:
        return False, "the cut folder's report is not marked incomplete"
    return True, None


def _captures_decode(run_dir: Path) -> tuple[bool, str | None]:
    import cv2

    for meta in sorted((run_dir / "captures").glob("*.json")):
        record = _read_json(meta)
        if record is None:
            return False, f"{meta.name} does not parse"
        for key in ("image", "mask"):
            if record.get(key) and cv2.imread(str(run_dir / record[key]), cv2.IMREAD_UNCHANGED) is None:
                return False, f"{record[key]} does not decode"
    return True, None
