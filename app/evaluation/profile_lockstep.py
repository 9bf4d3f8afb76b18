"""Where one lockstep flight's time goes: ``python -m app.evaluation.profile_lockstep --car sedan --seconds 60``.

Flies ``run_lockstep`` once (the evaluation's own runner, one torch/ONNX thread as an eval job has) with
wall-clock accumulators around its parts - perception (and its stages, from each result's
``timings_ms``), rendering, world steps, mission ticks - and prints seconds per part, per call and the
CPU time. No profiler: what is printed is what the parts cost in a normal run (issue 14's throughput
work starts from it; docs/evaluation.md "Throughput"). A capture's scoring render runs inside a mission
tick, so it counts in both of those lines.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import tempfile
import time

from app.drivers import lockstep
from perception import cnn
from sitl.physics import world
from sitl.render import render

# (owner, method, name) timed around every call
_PARTS = ((cnn.CnnPerception, "process", "perception"), (render.SceneRenderer, "render", "rendering"),
          (world.SimWorld, "step", "world steps"), (lockstep._Flight, "_tick", "mission ticks"))


@contextlib.contextmanager
def _timed(totals: dict, counts: collections.Counter, stages: dict):
    """Wrap each part's method to add its wall time to ``totals``; perception's stages go to ``stages``."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in _PARTS]

    def wrap(f, key):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                out = f(*args, **kwargs)
            finally:
                totals[key] += time.perf_counter() - t0
                counts[key] += 1
            if key == "perception":
                for stage, ms in out.timings_ms.items():
                    stages[stage] += ms / 1e3
            return out
        return timed

    try:
        for (owner, name, f), (_, _, key) in zip(saved, _PARTS):
            setattr(owner, name, wrap(f, key))
        yield
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)


def profile(car: str, seed: int, seconds: float, out_dir: str) -> dict:
    """{part: (seconds, calls)}, the perception stages' seconds, and the run's wall and CPU seconds."""
    totals, counts, stages = collections.defaultdict(float), collections.Counter(), collections.defaultdict(float)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with _timed(totals, counts, stages):
        summary = lockstep.run_lockstep(car, seed, perception="cnn", max_time_s=seconds, out_dir=out_dir,
                                        cnn=lockstep.CnnOptions(threads=1))
    return {"parts": {k: (totals[k], counts[k]) for k in totals}, "stages": dict(stages),
            "wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0,
            "flown_s": summary.get("duration_s"), "outcome": summary.get("outcome")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.evaluation.profile_lockstep", description=__doc__.splitlines()[0])
    ap.add_argument("--car", default="sedan")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds to fly (default 60)")
    ap.add_argument("--out", default=None, help="run folder (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        r = profile(args.car, args.seed, args.seconds, args.out or f"{tmp}/run")
    print(f"{args.car} seed {args.seed}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU (this process) for "
          f"{args.seconds:g} s flown ({r['outcome']})")
    for name, (s, n) in sorted(r["parts"].items(), key=lambda kv: -kv[1][0]):
        print(f"  {name:14s} {s:7.2f} s  {n:6d} calls  {1e3 * s / max(n, 1):7.2f} ms each")
    frames = max(r["parts"].get("perception", (0, 0))[1], 1)
    for stage, s in sorted(r["stages"].items(), key=lambda kv: -kv[1]):
        if stage != "total":
            print(f"    perception {stage:16s} {s:6.2f} s  {1e3 * s / frames:6.2f} ms a frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
