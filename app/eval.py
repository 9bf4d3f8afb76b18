"""``mavinspect eval``: the paper's evaluation (tables 6-7) on the simulator, in lockstep.

Runs every (car, seed) of the shipped non-template cars (``sitl.car.evaluation_car_names``)
with :func:`app.lockstep.run_lockstep` in a process pool, one run folder each under
``DIR/<car>-s<seed>/``, prints a per-car, per-part table (converged, true area vs target,
centroid offset) with totals, and writes ``DIR/summary.json``:
``convergence_rate`` (converged / parts asked), ``residual_error_pct`` (mean |A - A*| over
parts, percent of the image; a part never captured counts A = 0), ``collisions``,
``min_clearance_m``, per-part-kind totals, and ``runs`` (each run's summary and folder).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.oracle import OracleNoise

from .runlog import utc_now, write_json_atomic

SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0}


@dataclass(frozen=True)
class EvalJob:
    car: str
    seed: int
    out_dir: str
    sides: tuple[str, ...] | None = None
    camera: dict | None = None
    max_time_s: float = 400.0
    mission_file: str | None = None
    noise: OracleNoise = OracleNoise()  # the oracle's (``--oracle-noise/-drop/-latency``); seeded per run
    perception: str = "oracle"
    cnn: object = None  # app.lockstep.CnnOptions of a CNN evaluation


def camera_overrides(size: str | None, rate_hz: float | None) -> dict | None:
    """``--camera-size small`` (320x240, same field of view) and ``--camera-rate HZ``."""
    cam: dict = {}
    if size not in (None, "default", "small"):
        raise ValueError(f"--camera-size: expected 'default' or 'small', got {size!r}")
    if size == "small":
        cam.update(SMALL_CAMERA)
    if rate_hz is not None:
        if rate_hz <= 0:
            raise ValueError(f"--camera-rate: must be > 0 Hz, got {rate_hz}")
        cam["rate_hz"] = float(rate_hz)
    return cam or None


def run_job(job: EvalJob) -> dict:
    """One lockstep run (in a worker process); a crash becomes an 'aborted' summary."""
    from .lockstep import run_lockstep

    try:
        return run_lockstep(job.car, job.seed, mission_file=job.mission_file, out_dir=job.out_dir,
                            max_time_s=job.max_time_s, sides=job.sides, camera=job.camera, noise=job.noise,
                            perception=job.perception, cnn=job.cnn, argv=["mavinspect", "eval"])
    except Exception as exc:  # noqa: BLE001 - one bad run must not lose the others
        return {"outcome": f"aborted: {type(exc).__name__}: {exc}", "car": job.car, "seed": job.seed,
                "run_dir": job.out_dir, "parts": [], "collisions": 0, "min_clearance_m": None,
                "error": traceback.format_exc()}


def run_eval(out_dir: str | Path, cars: list[str] | None = None, seeds: list[int] = (0,), jobs: int = 2,
             sides: tuple[str, ...] | None = None, camera: dict | None = None,
             max_time_s: float = 400.0, mission_file: str | None = None, noise: OracleNoise = OracleNoise(),
             echo=print, perception: str = "oracle", cnn=None) -> dict:
    """Run the evaluation and write ``out_dir/summary.json``; returns that summary. ``noise``: the
    oracle's noise of every run (app.lockstep.run_lockstep seeds it with the run's seed);
    ``perception`` "cnn" flies the trained networks instead (``cnn``: app.lockstep.CnnOptions; with
    several jobs each run gets one torch thread unless ``cnn.threads`` says otherwise)."""
    from sitl.car import evaluation_car_names

    out = Path(out_dir)
    if (out / "summary.json").exists():
        raise ValueError(f"--out {out}: already holds an evaluation (summary.json exists)")
    names = list(cars) if cars else evaluation_car_names()
    unknown = sorted(set(names) - set(evaluation_car_names()) - {"template"})
    if unknown:
        raise ValueError(f"--cars: unknown car(s) {unknown}; shipped: {', '.join(evaluation_car_names())}")
    if jobs < 1:
        raise ValueError(f"--jobs: must be >= 1, got {jobs}")
    cnn = _cnn_options(perception, cnn, jobs)
    out.mkdir(parents=True, exist_ok=True)
    work = [EvalJob(c, int(s), str(out / f"{c}-s{s}"), sides, camera, max_time_s, mission_file, noise, perception, cnn)
            for s in seeds for c in names]
    t0, started = time.perf_counter(), utc_now()
    if jobs == 1:
        runs = [run_job(j) for j in work]
    else:
        with mp.get_context("spawn").Pool(min(jobs, len(work))) as pool:
            runs = []
            for r in pool.imap(run_job, work):
                runs.append(r)
                echo(f"  {r.get('car')}: {r['outcome']} ({len(runs)}/{len(work)})")
    summary = aggregate(runs)
    summary.update(started_utc=started, finished_utc=utc_now(), wall_time_s=time.perf_counter() - t0,
                   cars=names, seeds=list(seeds), camera=camera, sides=sides, perception=perception,
                   cnn=dataclasses.asdict(cnn) if cnn is not None else None,
                   oracle_noise={k: v for k, v in dataclasses.asdict(noise).items() if k != "seed"}
                   if perception == "oracle" else None)
    write_json_atomic(out / "summary.json", summary)
    echo(format_table(summary))
    return summary


def _cnn_options(perception: str, cnn, jobs: int):
    """The CNN options of every run (None for the oracle); fails before any run when the weights are missing."""
    if perception not in ("oracle", "cnn"):
        raise ValueError(f"--perception: expected oracle or cnn, got {perception!r}")
    if perception == "oracle":
        return None
    from .lockstep import CnnOptions
    from .perception_worker import PerceptionUnavailable, check_cnn_weights

    cnn = cnn or CnnOptions()
    try:
        check_cnn_weights(cnn.config_file)
    except PerceptionUnavailable as exc:
        raise ValueError(str(exc)) from None
    if cnn.threads is None and jobs > 1:
        cnn = dataclasses.replace(cnn, threads=1)
    return cnn


def aggregate(runs: list[dict]) -> dict:
    """Totals over runs: convergence rate, residual error, collisions, per part kind."""
    parts = [p for r in runs for p in r.get("parts", [])]
    asked = sum(len(r.get("parts", [])) for r in runs)
    conv = sum(bool(p["converged"]) for p in parts)
    errors = [abs(p["area_pct"] - p["area_target_pct"]) for p in parts]
    by_kind: dict[str, dict] = {}
    for p in parts:
        kind = p["name"].split("_")[0]
        k = by_kind.setdefault(kind, {"parts": 0, "converged": 0, "errors": []})
        k["parts"] += 1
        k["converged"] += bool(p["converged"])
        k["errors"].append(abs(p["area_pct"] - p["area_target_pct"]))
    clearances = [r["min_clearance_m"] for r in runs if r.get("min_clearance_m") is not None]
    return {
        "convergence_rate": conv / asked if asked else 0.0, "converged": conv, "parts": asked,
        "residual_error_pct": float(np.mean(errors)) if errors else None,
        "collisions": int(sum(r.get("collisions", 0) for r in runs)),
        "min_clearance_m": float(min(clearances)) if clearances else None,
        "completed_runs": sum(r["outcome"] == "completed" for r in runs),
        "per_part_kind": {k: {"parts": v["parts"], "converged": v["converged"],
                              "residual_error_pct": float(np.mean(v["errors"]))} for k, v in by_kind.items()},
        "mean_mission_time_s": float(np.mean([r["mission_time_s"] for r in runs if "mission_time_s" in r]))
        if any("mission_time_s" in r for r in runs) else None,
        "runs": runs,
    }


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_table(summary: dict) -> str:
    """Per car and part: converged, A vs A*, centroid offset; then totals (tables 6-7)."""
    lines = [f"{'car':12s} {'part':12s} {'conv':>4s} {'A %':>7s} {'A* %':>5s} {'|dA| %':>7s} {'offset':>7s}",
             "-" * 60]
    for r in summary["runs"]:
        for p in r.get("parts", []):
            lines.append(f"{r.get('car', '?'):12s} {p['name']:12s} {'yes' if p['converged'] else 'NO':>4s} "
                         f"{p['area_pct']:7.3f} {p['area_target_pct']:5.1f} "
                         f"{abs(p['area_pct'] - p['area_target_pct']):7.3f} {_fmt(p.get('centroid_offset'), '7.3f')}")
        lines.append(f"{r.get('car', '?'):12s} -> {r['outcome']}, {r.get('collisions', 0)} collisions, "
                     f"min clearance {_fmt(r.get('min_clearance_m'), '.2f')} m, "
                     f"{_fmt(r.get('mission_time_s'), '.0f')} s")
    lines.append("-" * 60)
    for kind, k in sorted(summary["per_part_kind"].items()):
        lines.append(f"{kind:12s} {k['converged']}/{k['parts']} converged, mean |A - A*| "
                     f"{k['residual_error_pct']:.3f} % of the image")
    lines.append(f"TOTAL: convergence {100 * summary['convergence_rate']:.2f} % ({summary['converged']}/"
                 f"{summary['parts']}), residual error {_fmt(summary['residual_error_pct'], '.4f')} % of the "
                 f"image, collisions {summary['collisions']}, min clearance "
                 f"{_fmt(summary['min_clearance_m'], '.2f')} m, completed runs {summary['completed_runs']}/"
                 f"{len(summary['runs'])}")
    if summary.get("perception") == "cnn":
        c = summary.get("cnn") or {}
        lines.append(f"perception: cnn, fusion {c.get('fusion', 'as configured')}, modelled worker latency "
                     f"{1e3 * c.get('latency_s', 0):.0f} ms per frame")
        return "\n".join(lines)
    noise = {k: v for k, v in (summary.get("oracle_noise") or {}).items() if v}
    lines.append("oracle noise: " + (", ".join(f"{k} {v:g}" for k, v in noise.items()) if noise else "none"))
    return "\n".join(lines)
