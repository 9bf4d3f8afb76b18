"""``mavinspect eval``: the paper's evaluation (tables 6-7) on the simulator, in lockstep.

Runs every (car, seed) of the shipped non-template cars (``sitl.car.evaluation_car_names``),
or of the cars given (shipped names or car YAML files), plus ``random_cars`` procedural cars per
seed (app/eval_cars.py: drawn from the seed, written to ``DIR/cars/``, each flown with its seed)
with :func:`app.lockstep.run_lockstep` in a process pool, one run folder each under
``DIR/<car>-s<seed>/``, prints a per-car, per-part table (converged, true area vs target,
centroid offset) with totals, and writes ``DIR/summary.json``:
``convergence_rate`` (converged / parts asked), ``residual_error_pct`` (mean |A - A*| over
parts, percent of the image; a part never captured counts A = 0), ``collisions``,
``min_clearance_m``, per-part-kind totals, ``runs`` (each run's summary and folder, with the car's
``style`` and, for a YAML car, its ``car_file``) and, with random cars, ``random_cars`` (each car's
name, style, seed, index, file and main proportions).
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
    name: str | None = None  # the car's name in the table when ``car`` is a YAML path
    style: str | None = None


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
        r = run_lockstep(job.car, job.seed, mission_file=job.mission_file, out_dir=job.out_dir,
                         max_time_s=job.max_time_s, sides=job.sides, camera=job.camera, noise=job.noise,
                         perception=job.perception, cnn=job.cnn, argv=["mavinspect", "eval"])
    except Exception as exc:  # noqa: BLE001 - one bad run must not lose the others
        r = {"outcome": f"aborted: {type(exc).__name__}: {exc}", "car": job.car, "seed": job.seed,
             "run_dir": job.out_dir, "parts": [], "collisions": 0, "min_clearance_m": None,
             "error": traceback.format_exc()}
    if job.name is not None and job.name != job.car:
        r["car"], r["car_file"] = job.name, job.car
    r["style"] = job.style
    return r


def run_eval(out_dir: str | Path, cars: list[str] | None = None, seeds: list[int] = (0,), jobs: int = 2,
             sides: tuple[str, ...] | None = None, camera: dict | None = None,
             max_time_s: float = 400.0, mission_file: str | None = None, noise: OracleNoise = OracleNoise(),
             echo=print, perception: str = "oracle", cnn=None, random_cars: int | None = None) -> dict:
    """Run the evaluation and write ``out_dir/summary.json``; returns that summary. ``cars``: shipped
    names and car YAML paths (default: the 12 evaluation cars, or none with ``random_cars``), each
    flown with every seed; ``random_cars`` N: N procedural cars drawn from each seed
    (app/eval_cars.py), written to ``out_dir/cars/NAME.yaml`` and flown once, with that seed.
    ``noise``: the oracle's noise of every run (app.lockstep.run_lockstep seeds it with the run's
    seed); ``perception`` "cnn" flies the trained networks instead (``cnn``: app.lockstep.CnnOptions;
    with several jobs each run gets one torch thread unless ``cnn.threads`` says otherwise)."""
    from .eval_cars import check_names, random_cars as draw, resolve_cars, write_random_cars

    out = Path(out_dir)
    if (out / "summary.json").exists():
        raise ValueError(f"--out {out}: already holds an evaluation (summary.json exists)")
    given = resolve_cars(cars, default_all=random_cars is None)
    # every draw checked (1 <= N <= 999, seeds >= 0) before anything is written
    drawn_names = [n for s in seeds for n, _ in draw(random_cars, s)] if random_cars is not None else []
    check_names([c.name for c in given] + drawn_names)
    if len(set(seeds)) < len(seeds):
        raise ValueError(f"--seed: a seed is given twice ({' '.join(str(s) for s in seeds)})")
    if jobs < 1:
        raise ValueError(f"--jobs: must be >= 1, got {jobs}")
    cnn = _cnn_options(perception, cnn, jobs)
    out.mkdir(parents=True, exist_ok=True)
    drawn = write_random_cars(out / "cars", random_cars, seeds) if random_cars is not None else []

    def job(c, s):
        return EvalJob(c.ref, int(s), str(out / f"{c.name}-s{s}"), sides, camera, max_time_s, mission_file, noise,
                       perception, cnn, name=c.name, style=c.spec.style)

    work = [job(c, s) for s in seeds for c in given + [d for d in drawn if d.seed == int(s)]]
    names = list(dict.fromkeys(c.name for c in given + drawn))
    t0, started = time.perf_counter(), utc_now()
    if jobs == 1:
        runs = []
        for j in work:
            runs.append(run_job(j))
            echo(f"  {runs[-1].get('car')}: {runs[-1]['outcome']} ({len(runs)}/{len(work)})")
    else:
        with mp.get_context("spawn").Pool(min(jobs, len(work))) as pool:
            runs = []
            for r in pool.imap(run_job, work):
                runs.append(r)
                echo(f"  {r.get('car')}: {r['outcome']} ({len(runs)}/{len(work)})")
    summary = aggregate(runs)
    summary.update(started_utc=started, finished_utc=utc_now(), wall_time_s=time.perf_counter() - t0,
                   cars=names, seeds=list(seeds), camera=camera,
                   car_files={c.name: c.file for c in given + drawn if c.file},
                   random_cars={"per_seed": random_cars, "cars": [d.describe() for d in drawn]} if drawn else None, sides=sides, perception=perception,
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
    w = max([12] + [len(str(r.get("car", "?"))) for r in summary["runs"]])  # random-1000-03-hatchback
    lines = [f"{'car':{w}s} {'part':12s} {'conv':>4s} {'A %':>7s} {'A* %':>5s} {'|dA| %':>7s} {'offset':>7s}",
             "-" * (w + 48)]
    for r in summary["runs"]:
        car = str(r.get("car", "?"))
        for p in r.get("parts", []):
            lines.append(f"{car:{w}s} {p['name']:12s} {'yes' if p['converged'] else 'NO':>4s} "
                         f"{p['area_pct']:7.3f} {p['area_target_pct']:5.1f} "
                         f"{abs(p['area_pct'] - p['area_target_pct']):7.3f} {_fmt(p.get('centroid_offset'), '7.3f')}")
        lines.append(f"{car:{w}s} -> {r['outcome']}, {r.get('collisions', 0)} collisions, "
                     f"min clearance {_fmt(r.get('min_clearance_m'), '.2f')} m, "
                     f"{_fmt(r.get('mission_time_s'), '.0f')} s")
    lines.append("-" * (w + 48))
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
