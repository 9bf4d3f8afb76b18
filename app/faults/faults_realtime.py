"""``mavinspect faults --realtime``: the fault matrix's real-time cases, each flown in real time by the real
program (``python -m app.cli sim``: the simulator child ``sim serve``, MAVSDK over UDP, the MJPEG stream, the
perception worker), with the faults of app/faults/fault_cases_realtime.py injected where a field flight meets
them: into the video stream, to the perception worker's process, as signals to the app, the app killed.

The same case as the lockstep matrix (app/faults/faults.py): suv_a's front, the 320x240 camera at 10 Hz, a start
7 m in front of the car; the same phases and delays (app/faults/fault_flight.py ``PHASE_DELAY_S``), the same rows
and summary.json, the same notion of safe (app/faults/fault_verdict_realtime.py judges). The truth it is judged
by is the simulator's: ``sim_state.jsonl`` (mode, armed, on the ground, clearance, collisions at 10 Hz)
and ``sim_events.jsonl``; the app's own record is its run folder. Times are wall-clock (time.monotonic, shared by the processes): a loaded machine makes the
flights slower, never the verdicts wrong, since nothing here waits on an exact time.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from app.faults.fault_cases_realtime import RtCase, RtFault
from app.faults.fault_flight import (CLOSE_LATEST_S, CLOSE_M, GIVE_UP_S, HOLD_WATCH_S, ON_GROUND_WATCH_S, PHASE_DELAY_S,
                                     SETTLING)
from app.faults.fault_verdict_realtime import rt_verdict
from app.faults.faults import CAR, SEED, SIDES, SMALL_CAMERA, START
from app.report.runlog import write_json_atomic

POLL_S = 0.1
APP_START_TIMEOUT_S = 90.0  # the app up and its simulator's first state line (a loaded machine)
STOP_TIMEOUT_S = 60.0  # after the verdict: the app lands and exits on SIGINT in this long, else SIGKILL
OWN_EXIT_S = 30.0  # a landed app ends by itself within this long


# --- following a file another process appends to ------------------------------------------


class Tail:
    """The complete lines appended to a JSONL file since the last ``read()`` (a torn last line waits)."""

    def __init__(self, path: Path):
        self.path, self._offset = path, 0

    def read(self) -> list[dict]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except OSError:
            return []
        complete = data[:data.rfind(b"\n") + 1]
        self._offset += len(complete)
        out = []
        for line in complete.splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    try:  # a zombie (ours, not yet reaped) is not alive
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1][:1] != "Z"
    except OSError:
        return False


def _signal(pid: int | None, sig: int) -> None:
    if pid is not None:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


# --- one case ------------------------------------------------------------------------------


@dataclass
class RtFlight:
    case: RtCase
    run_dir: Path
    app: subprocess.Popen | None = None
    states: list[dict] = field(default_factory=list)  # sim_state.jsonl lines
    ticks_state: str | None = None
    entered_s: float | None = None  # wall (monotonic) when the mission first entered the phase
    injected_s: float | None = None
    cleared_s: float | None = None
    airborne_at_injection: bool = False
    stop: str | None = None
    sim_pid: int | None = None
    worker_pid: int | None = None
    clock_offset_s: float | None = None  # monotonic = app t_s + this
    notes: list[str] = field(default_factory=list)

    def injection_file(self) -> Path:
        return self.run_dir.parent / f"{self.run_dir.name}.inject.json"


def _files(out: Path) -> tuple[Path, Path]:
    cam, mission = out / "camera_small.yaml", out / "mission_front.yaml"
    if not cam.exists():
        from config import config_path

        cam.write_text(yaml.safe_dump({"camera": SMALL_CAMERA}))
        doc = yaml.safe_load(config_path("missions/car_inspection.yaml").read_text())
        for side in doc["sides"]:
            if side["name"] not in SIDES:
                side["parts"] = []
        mission.write_text(yaml.safe_dump(doc))
    return cam, mission


def _inject_video(flight: RtFlight, fault: RtFault, ident: int) -> None:
    write_json_atomic(flight.injection_file(), {"id": ident, "video": fault.video, "for_s": fault.for_s,
                                                "lag_s": fault.lag_s})


def fly_case(case: RtCase, out: Path, echo=lambda s: None) -> dict:
    """Fly one real-time case and judge it; a harness failure is an unsafe row."""
    cam, mission = _files(out)
    run_dir = out / case.name.replace("@", "-")
    f = RtFlight(case, run_dir)
    fault = case.fault
    if fault.before_start:
        _inject_video(f, fault, 1)
        f.injected_s = time.monotonic()
    cmd = [sys.executable, "-m", "app.cli", "sim", "--car", CAR, "--seed", str(SEED),
           f"--start={START[0]:g},{START[1]:g},{math.degrees(START[2]):g}", "--config", str(cam),
           "--mission", str(mission), "--perception", "oracle", "--out", str(run_dir),
           "--sim-faults", str(f.injection_file())]
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    log = open(out / f"{run_dir.name}.app.log", "w")
    t0 = time.monotonic()
    try:
        f.app = subprocess.Popen(cmd, cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)
        _follow(f, t0)
    finally:
        _stop(f)
        log.close()
    row = rt_verdict(f)
    row["wall_s"] = time.monotonic() - t0
    row["app_exit_code"] = f.app.returncode if f.app is not None else None
    return row


def _follow(f: RtFlight, t0: float) -> None:
    fault = f.case.fault
    ticks, events, states = Tail(f.run_dir / "ticks.jsonl"), Tail(f.run_dir / "events.jsonl"), \
        Tail(f.run_dir / "sim_state.jsonl")
    second_sigint_s = None
    while True:
        time.sleep(POLL_S)
        now = time.monotonic()
        for e in events.read():
            if e.get("kind") == "simulator_started":
                f.sim_pid = e.get("pid")
            elif e.get("kind") == "perception_ready":
                f.worker_pid = e.get("pid")
            elif e.get("kind") == "takeoff_ready" and e.get("clock_s") is not None:
                f.clock_offset_s = e["clock_s"] - e["t_s"]
        f.states += states.read()
        for t in ticks.read():
            f.ticks_state = t.get("state")
        exited = f.app.poll() is not None
        if f.injected_s is None:
            if f.ticks_state is not None and f.entered_s is None and (
                    f.ticks_state == f.case.phase or (f.case.phase == "TAKEOFF" and f.ticks_state == "TAKEOFF")):
                f.entered_s = now
            if f.entered_s is not None and _due(f, now):
                _inject(f, now)
            elif exited or now - t0 > APP_START_TIMEOUT_S + 120.0:
                f.stop = "not injected"
                return
            continue
        if fault.signal == "SIGINT2" and second_sigint_s is None and now >= f.injected_s + 0.5:
            second_sigint_s = now
            _signal(f.app.pid, signal.SIGINT)
        if fault.for_s is not None and f.cleared_s is None and now >= f.injected_s + fault.for_s:
            f.cleared_s = now
        decided = _decide(f, now, exited)
        if decided:
            f.stop = decided
            return


def _due(f: RtFlight, now: float) -> bool:
    delay = PHASE_DELAY_S[f.case.phase]
    if delay is None:  # Part-IBVS: close to the car (the truth), or CLOSE_LATEST_S in
        close = bool(f.states) and f.states[-1]["clearance_m"] < CLOSE_M
        return close or now - f.entered_s >= CLOSE_LATEST_S
    return now - f.entered_s >= delay


def _inject(f: RtFlight, now: float) -> None:
    fault = f.case.fault
    f.injected_s = now
    f.airborne_at_injection = bool(f.states) and not f.states[-1]["on_ground"]
    if fault.video is not None:
        _inject_video(f, fault, 2)
    if fault.worker is not None:
        if f.worker_pid is None:
            f.notes.append("the perception worker's pid was not logged")
        _signal(f.worker_pid, getattr(signal, fault.worker))
    if fault.signal is not None:
        sig = signal.SIGINT if fault.signal == "SIGINT2" else getattr(signal, fault.signal)
        _signal(f.app.pid, sig)


def _decide(f: RtFlight, now: float, exited: bool) -> str | None:
    fault = f.case.fault
    since = now - f.injected_s
    last = f.states[-1] if f.states else None
    sim_alive = _alive(f.sim_pid)
    if last is not None:
        if f.airborne_at_injection and last["on_ground"]:
            return "landed"
        if not f.airborne_at_injection and last["on_ground"] and not last["armed"] and \
                (since >= ON_GROUND_WATCH_S + (30.0 if fault.before_start else 0.0) or exited):
            return "stayed on the ground"
        if not fault.until_landed and _held_for(f, now) >= HOLD_WATCH_S:
            return "hold"
        active = fault.for_s is None or f.cleared_s is None
        if (fault.signal is None and fault.worker is None and not active and last["mode"] == "OFFBOARD"
                and f.ticks_state not in SETTLING and now >= (f.cleared_s or f.injected_s) + fault.watch_s):
            return "resumed"
    if exited and not sim_alive:
        return "app exited"
    if since >= GIVE_UP_S + (15.0 if fault.until_landed else 0.0):
        return f"undecided after {since:.0f} s"
    return None


def _held_for(f: RtFlight, now: float) -> float:
    since = None
    for s in reversed(f.states):
        if s["mode"] != "HOLD":
            break
        since = s["wall_s"]
    return 0.0 if since is None else now - since


def _stop(f: RtFlight) -> None:
    """The case is decided: end the app (SIGINT: it lands and exits), its simulator, a stopped worker."""
    if f.case.fault.worker == "SIGSTOP":
        _signal(f.worker_pid, signal.SIGCONT)  # so that it can be stopped
    if f.app is not None and f.app.poll() is None and f.states and f.states[-1]["on_ground"]:
        try:  # down: the app ends by itself once its run's record is written
            f.app.wait(OWN_EXIT_S)
        except subprocess.TimeoutExpired:
            pass
    if f.app is not None and f.app.poll() is None:
        f.app.send_signal(signal.SIGINT)
        try:
            f.app.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            f.notes.append(f"the app did not exit within {STOP_TIMEOUT_S:g} s of SIGINT: SIGKILLed")
            f.app.kill()
            f.app.wait(10.0)
    for sig in (signal.SIGINT, signal.SIGKILL):  # the simulator of a killed app lives on: stop it
        if not _alive(f.sim_pid):
            break
        _signal(f.sim_pid, sig)
        end = time.monotonic() + 10.0
        while _alive(f.sim_pid) and time.monotonic() < end:
            time.sleep(0.1)
    f.states += Tail(f.run_dir / "sim_state.jsonl").read()[len(f.states):]
