"""``mavinspect faults``: the fault matrix. Every fault of app/faults/fault_cases.py injected in each phase where
it matters, one short lockstep flight per case (suv_a's front, the small camera, a start in front of
it), each judged by app/faults/fault_flight.py; a progress line per case, then one row per case, and
``DIR/summary.json``: ``cases`` (fault, phase, outcome, safe, time_to_safe_s, min_clearance_m,
data_intact, reason, ...), ``total``, ``safe_count``, ``data_intact_count``, ``collisions``.

``--realtime``: the real-time cases instead (app/faults/fault_cases_realtime.py, flown by app/faults/faults_realtime.py):
the real program flown through MAVSDK against the simulator child, with video, perception-worker, signal
and kill faults; one at a time, the same rows and summary.json.
"""

from __future__ import annotations

import fnmatch
import math
import multiprocessing as mp
import time
import traceback
from pathlib import Path

from app.report.runlog import utc_now, write_json_atomic

CAR, SEED = "suv_a", 0
START = (7.0, 0.5, math.pi)  # in front of the car, facing it: the shortest flight to the front's parts
SIDES = ("front",)
# The small camera at 10 Hz (as tests/recordings.py flies): a third of the rendering of 30 Hz.
SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0, "cx_px": 160.0, "cy_px": 120.0,
                "rate_hz": 10.0}
MAX_TIME_S = 90.0  # simulated; a case decides long before (app/faults/fault_flight.py GIVE_UP_S)


def select(pattern: str | None, realtime: bool = False):
    """The cases whose name ``fault@PHASE`` matches ``pattern`` (fnmatch; a plain word matches as a
    substring, case-insensitive); every case without one. ValueError when none matches."""
    from app.faults.fault_cases import all_cases
    from app.faults.fault_cases_realtime import all_rt_cases

    cases = all_rt_cases() if realtime else all_cases()
    if not pattern:
        return cases
    glob = pattern if any(c in pattern for c in "*?[") else f"*{pattern}*"
    chosen = [c for c in cases if fnmatch.fnmatch(c.name.lower(), glob.lower())]
    if not chosen:
        raise ValueError(f"--only {pattern!r}: matches no case (names are fault@PHASE, e.g. "
                         f"{cases[0].name}; see docs/faults.md)")
    return chosen


def run_case(case, out_dir: str) -> dict:
    """Fly one case and judge it (in a worker process); a crash of the harness is an unsafe row."""
    from config import load_sim_config

    from app.faults.fault_flight import CaseHooks, verdict
    from app.drivers.lockstep import default_safety, run_lockstep

    t0 = time.perf_counter()
    hooks = CaseHooks(case)
    out = Path(out_dir)
    try:
        safety = default_safety(load_sim_config(), **(case.fault.safety or {}))
        summary = run_lockstep(CAR, SEED, out_dir=out, sides=SIDES, camera=SMALL_CAMERA, start=START,
                               max_time_s=MAX_TIME_S, safety_cfg=safety, faults=hooks,
                               argv=["mavinspect", "faults", "--only", case.name])
        row = verdict(hooks, summary, out)
    except Exception as exc:  # noqa: BLE001 - one broken case must not lose the others
        row = {"case": case.name, "fault": case.fault.name, "group": case.fault.group, "phase": case.phase,
               "outcome": "harness error", "safe": False, "time_to_safe_s": None, "min_clearance_m": None,
               "data_intact": False, "collisions": None, "run_outcome": None,
               "reason": f"{type(exc).__name__}: {exc}", "error": traceback.format_exc(), "run_dir": str(out)}
    row["wall_s"] = time.perf_counter() - t0
    return row


def _job(args):
    """A worker's case, by name (the table's makers are lambdas: they do not pickle)."""
    from app.faults.fault_cases import all_cases

    name, out_dir = args
    return run_case(next(c for c in all_cases() if c.name == name), out_dir)


def _print(text: str) -> None:
    print(text, flush=True)


def run_matrix(out: Path, pattern: str | None = None, jobs: int = 2, echo=_print, realtime: bool = False) -> dict:
    """Run the selected cases (``jobs`` at once; real-time cases one at a time), echo progress and the
    table, write out/summary.json."""
    cases = select(pattern, realtime=True) if realtime else select(pattern)
    if jobs < 1:
        raise ValueError(f"--jobs: must be >= 1, got {jobs}")
    if (out / "summary.json").exists():
        raise ValueError(f"--out {out}: already holds a fault matrix (summary.json exists)")
    out.mkdir(parents=True, exist_ok=True)
    work = [(c, str(out / c.name.replace("@", "-"))) for c in cases]
    t0, started, rows = time.perf_counter(), utc_now(), []
    if realtime:  # real time, one at a time: two flights at once would share the cores the clock needs
        jobs = 1
    echo(f"fault matrix: {len(work)} {'real-time' if realtime else 'lockstep'} case(s), {jobs} at a time, "
         f"runs in {out}/")

    def progress(row):
        rows.append(row)
        echo(f"[{len(rows):3d}/{len(work)}] {row['case']:<36} {row['outcome']:<22} "
             f"{'safe' if row['safe'] else 'UNSAFE':<6} ({row['wall_s']:.0f} s)")

    if realtime:
        from app.faults.faults_realtime import fly_case

        for c, _ in work:
            progress(fly_case(c, out))
    elif jobs == 1:
        for w in work:
            progress(run_case(*w))
    else:
        with mp.get_context("spawn").Pool(jobs) as pool:
            for row in pool.imap_unordered(_job, [(c.name, d) for c, d in work]):
                progress(row)
    order = {c.name: k for k, c in enumerate(cases)}
    rows.sort(key=lambda r: order[r["case"]])
    summary = {"started_utc": started, "wall_time_s": time.perf_counter() - t0, "realtime": realtime,
               "car": CAR, "seed": SEED,
               "sides": list(SIDES), "start_ned": list(START), "only": pattern, "cases": rows, "total": len(rows),
               "safe_count": sum(r["safe"] for r in rows), "data_intact_count": sum(r["data_intact"] for r in rows),
               "collisions": sum(r["collisions"] or 0 for r in rows)}
    write_json_atomic(out / "summary.json", summary)
    echo(format_table(summary))
    return summary


def _num(v, unit="") -> str:
    return "-" if v is None else f"{v:.2f}{unit}"


def format_table(summary: dict) -> str:
    head = f"{'fault':<20} {'phase':<13} {'outcome':<22} {'safe':<5} {'to safe':>8} {'closest':>8} {'data':<5}"
    lines = [head, "-" * len(head)]
    for r in summary["cases"]:
        lines.append(f"{r['fault']:<20} {r['phase']:<13} {r['outcome']:<22} {'yes' if r['safe'] else 'NO':<5} "
                     f"{_num(r['time_to_safe_s'], ' s'):>8} {_num(r['min_clearance_m'], ' m'):>8} "
                     f"{'ok' if r['data_intact'] else 'LOST':<5}")
        if not r["safe"]:
            lines.append(f"    why: {r['reason']}")
    lines.append(f"{summary['safe_count']}/{summary['total']} safe, {summary['data_intact_count']}/{summary['total']} "
                 f"data intact, {summary['collisions']} collision(s), {summary['wall_time_s']:.0f} s")
    return "\n".join(lines)


def add_faults_arguments(p) -> None:
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="DIR/summary.json and one run folder per case")
    p.add_argument("--only", default=None, metavar="PATTERN",
                   help="only the cases whose name fault@PHASE matches (a glob, or a word it contains: "
                        "'link', 'PART_IBVS', 'video_stop*@TAKEOFF')")
    p.add_argument("--realtime", action="store_true",
                   help="the real-time cases instead: the program flown through MAVSDK against the simulator "
                        "child, with video, perception-worker, signal and kill faults (one at a time)")
    p.add_argument("--jobs", type=int, default=2, help="cases flown at once (default 2)")


def cmd_faults(args) -> int:
    """Exit 0 when every case is safe with its data intact, 1 otherwise, 2 for what cannot run."""
    summary = run_matrix(args.out, args.only, args.jobs, realtime=args.realtime)
    return 0 if summary["safe_count"] == summary["total"] == summary["data_intact_count"] else 1
