"""``mavinspect eval``: the paper's evaluation (tables 6-7) on the simulator, in lockstep.

Runs every (car, seed) of the shipped non-template cars (``sitl.cars.car.evaluation_car_names``),
or of the cars given (shipped names or car YAML files), plus ``random_cars`` procedural cars per
seed (app/evaluation/eval_cars.py: drawn from the seed, written to ``DIR/cars/``, each flown with its seed)
with :func:`app.drivers.lockstep.run_lockstep` in a process pool, one run folder each under
``DIR/<car>-s<seed>/``, prints a per-car, per-part table (converged, true area vs target,
centroid offset) with totals, and writes ``DIR/summary.json``:
``convergence_rate`` (converged / parts asked), ``residual_error_pct`` (mean |A - A*| over
parts, percent of the image; a part never captured counts A = 0), ``collisions``,
``min_clearance_m``, per-part-kind totals, ``runs`` (each run's summary and folder, with the car's
``style`` and, for a YAML car, its ``car_file``) and, with random cars, ``random_cars`` (each car's
name, style, seed, index, file and main proportions).
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.oracle import OracleNoise

from app.evaluation.eval_progress import Progress, RunTicker
from app.evaluation.eval_report import write_eval_report
from app.evaluation.eval_stats import aggregate
from app.evaluation.eval_tables import format_table, table6_markdown, table7_markdown
from app.report.runlog import utc_now, write_json_atomic, write_text_atomic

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
    cnn: object = None  # app.drivers.lockstep.CnnOptions of a CNN evaluation
    name: str | None = None  # the car's name in the table when ``car`` is a YAML path
    style: str | None = None
    variant: str = "nominal"  # app/evaluation/eval_variants.py Variant.name
    index: int = 0  # the job's place in the evaluation (its summary's place in ``runs``)
    progress: object = None  # a queue taking RunTicker's messages (app/evaluation/eval_progress.py)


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


def run_job(job: EvalJob) -> tuple[int, dict]:
    """One lockstep run (in a worker process): (its index, its summary); a crash becomes an 'aborted'
    summary with the traceback, so the other runs go on."""
    from app.evaluation.eval_variants import variant_named
    from app.drivers.lockstep import run_lockstep

    ticker = RunTicker(job.index, job.progress.put) if job.progress is not None else None
    try:
        r = run_lockstep(job.car, job.seed, mission_file=job.mission_file, out_dir=job.out_dir,
                         max_time_s=job.max_time_s, sides=job.sides, camera=job.camera, noise=job.noise,
                         perception=job.perception, cnn=job.cnn, argv=["mavinspect", "eval"],
                         variant=variant_named(job.variant), on_tick=ticker)
    except Exception as exc:  # noqa: BLE001 - one bad run must not lose the others
        r = {"outcome": f"aborted: {type(exc).__name__}: {exc}", "car": job.car, "seed": job.seed,
             "run_dir": job.out_dir, "parts": [], "collisions": 0, "min_clearance_m": None,
             "error": traceback.format_exc()}
    if job.name is not None and job.name != job.car:
        r["car"], r["car_file"] = job.name, job.car
    r.update(style=job.style, seed=job.seed, variant=job.variant)
    return job.index, r


class _Inline:
    """The progress queue of an evaluation run in this process (``--jobs 1``)."""

    def __init__(self, progress: Progress):
        self.progress = progress

    def put(self, message) -> None:
        self.progress.update(message)


@contextlib.contextmanager
def _terminate_on_sigterm():
    """SIGTERM raises SystemExit here, so the pool's context terminates its workers (Python's default
    SIGTERM kills this process alone and leaves them flying their runs, orphaned); restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _one_render_thread() -> None:
    """A pool worker renders on its own thread: Mesa's llvmpipe otherwise starts a rasteriser thread per
    core in every worker, and with a job per core they fight. The pixels are the same (llvmpipe's tiles
    do not depend on its thread count: tests/integration/test_render_threads.py), and a 640x480 frame
    costs 15.7 ms of CPU instead of 18.4 ms (200 renders of the sedan, quiet 2-core machine)."""
    os.environ.setdefault("LP_NUM_THREADS", "1")


def _fly(work: list[EvalJob], jobs: int, progress: Progress) -> list[dict]:
    """Every job's summary, in the jobs' order whatever order they finish in (so the figures do not
    depend on ``jobs``)."""
    runs: dict[int, dict] = {}
    if jobs == 1:
        for j in work:
            i, r = run_job(dataclasses.replace(j, progress=_Inline(progress)))
            runs[i] = r
            progress.finished(i, r)
        return [runs[i] for i in range(len(work))]
    ctx = mp.get_context("spawn")
    with _terminate_on_sigterm(), ctx.Manager() as manager, \
            ctx.Pool(min(jobs, len(work)), initializer=_one_render_thread) as pool:
        queue = manager.Queue()
        pending = pool.imap_unordered(run_job, [dataclasses.replace(j, progress=queue) for j in work])
        while len(runs) < len(work):
            try:
                i, r = pending.next(timeout=0.5)
            except mp.TimeoutError:
                pass
            else:
                runs[i] = r
                progress.finished(i, r)
            while not queue.empty():
                progress.update(queue.get_nowait())
    return [runs[i] for i in range(len(work))]


def run_eval(out_dir: str | Path, cars: list[str] | None = None, seeds: list[int] = (0,), jobs: int = 2,
             sides: tuple[str, ...] | None = None, camera: dict | None = None,
             max_time_s: float = 400.0, mission_file: str | None = None, noise: OracleNoise = OracleNoise(),
             echo=print, perception: str = "oracle", cnn=None, random_cars: int | None = None,
             conditions: list[str] | None = None, ablations: list[str] | None = None,
             command: str = "mavinspect eval", progress_stream=None) -> dict:
    """Run the evaluation and write ``out_dir/summary.json``, ``table6.md``, ``table7.md`` and
    ``report.html``; returns the summary. ``cars``: shipped names and car YAML paths (default: the 12
    evaluation cars, or none with ``random_cars``), each flown with every seed; ``random_cars`` N: N
    procedural cars drawn from each seed (app/evaluation/eval_cars.py), written to ``out_dir/cars/NAME.yaml`` and
    flown once, with that seed. ``conditions`` / ``ablations``: app/evaluation/eval_variants.py (every condition
    alone, then each ablation under each condition; default nominal only); a nominal run's folder is
    ``out_dir/<car>-s<seed>``, another variant's ``out_dir/<variant>/<car>-s<seed>``.
    ``noise``: the oracle's noise of every run (app.drivers.lockstep.run_lockstep seeds it with the run's
    seed); ``perception`` "cnn" flies the trained networks instead (``cnn``: app.drivers.lockstep.CnnOptions;
    with several jobs each run gets one torch thread unless ``cnn.threads`` says otherwise)."""
    from app.evaluation.eval_cars import check_names, random_cars as draw, resolve_cars, write_random_cars
    from app.evaluation.eval_variants import inert_ablations, variants as make_variants

    out = Path(out_dir)
    if (out / "summary.json").exists():
        raise ValueError(f"--out {out}: already holds an evaluation (summary.json exists)")
    groups = make_variants(conditions, ablations, perception)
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

    def job(v, c, s, i):
        folder = out if v.is_nominal else out / v.name
        return EvalJob(c.ref, int(s), str(folder / f"{c.name}-s{s}"), sides, camera, max_time_s, mission_file, noise,
                       perception, cnn, name=c.name, style=c.spec.style, variant=v.name, index=i)

    pairs = [(v, c, s) for v in groups for s in seeds for c in given + [d for d in drawn if d.seed == int(s)]]
    work = [job(v, c, s, i) for i, (v, c, s) in enumerate(pairs)]
    labels = [(f"{v.name}/" if len(groups) > 1 else "") + f"{c.name}-s{s}" for v, c, s in pairs]
    names = list(dict.fromkeys(c.name for c in given + drawn))
    from mission.plan import load_mission

    inert = inert_ablations(ablations, *load_mission(mission_file))
    for name, why in inert.items():
        echo(f"note: --ablation {name}: {why}")
    t0, started = time.perf_counter(), utc_now()
    progress = Progress(len(work), labels, echo=echo, stream=progress_stream)
    echo(f"mavinspect eval: {len(work)} runs ({len(names)} cars x {len(seeds)} seeds x {len(groups)} variants: "
         f"{', '.join(v.name for v in groups)}), {min(jobs, len(work))} at a time, {perception} perception")
    try:
        runs = _fly(work, jobs, progress)
    finally:
        progress.close()
    per_variant = {v.name: {**{k: x for k, x in aggregate([r for r in runs if r["variant"] == v.name]).items()
                               if k != "runs"}, **v.describe()} for v in groups}
    first = per_variant[groups[0].name]
    summary = {**{k: x for k, x in first.items() if k not in ("name", "condition_doc", "ablation_doc")},
               "variant": groups[0].name, "variants": per_variant, "runs": runs,
               "completed_runs": sum(r["outcome"] == "completed" for r in runs),
               "crashed_runs": sum(bool(r.get("error")) for r in runs)}
    summary.update(started_utc=started, finished_utc=utc_now(), wall_time_s=time.perf_counter() - t0,
                   command=command, inert_ablations=inert, cars=names, seeds=list(seeds), camera=camera,
                   car_files={c.name: c.file for c in given + drawn if c.file},
                   random_cars={"per_seed": random_cars, "cars": [d.describe() for d in drawn]} if drawn else None,
                   sides=sides, perception=perception,
                   cnn=dataclasses.asdict(cnn) if cnn is not None else None,
                   oracle_noise={k: v for k, v in dataclasses.asdict(noise).items() if k != "seed"}
                   if perception == "oracle" else None)
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "table6.md", table6_markdown(summary, command))
    write_text_atomic(out / "table7.md", table7_markdown(summary, command))
    write_eval_report(summary, out)
    echo(format_table(summary))
    echo(f"wrote {out / 'summary.json'}, {out / 'table6.md'}, {out / 'table7.md'}, {out / 'report.html'}")
    return summary


def _cnn_options(perception: str, cnn, jobs: int):
    """The CNN options of every run (None for the oracle); fails before any run when the weights are missing."""
    if perception not in ("oracle", "cnn"):
        raise ValueError(f"--perception: expected oracle or cnn, got {perception!r}")
    if perception == "oracle":
        return None
    from app.drivers.lockstep import CnnOptions
    from app.drivers.perception_worker import PerceptionUnavailable, check_cnn_weights

    cnn = cnn or CnnOptions()
    try:
        check_cnn_weights(cnn.config_file)
    except PerceptionUnavailable as exc:
        raise ValueError(str(exc)) from None
    if cnn.threads is None and jobs > 1:
        cnn = dataclasses.replace(cnn, threads=1)
    return cnn
