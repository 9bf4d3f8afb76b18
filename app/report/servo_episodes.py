"""Why a part did or did not converge: ``python -m app.report.servo_episodes RUN_DIR``.

Reads a run folder's ``ticks.jsonl`` (its ``servo`` records, mission/behaviours.py ``_servo_mask``) and
``events.jsonl``, and prints one line per Part-IBVS episode (a part from entering the state to leaving
it): how long, whether it was captured, the frames measured and how often each convergence band held
(area within its tolerance of A*, centroid within its tolerance of the half-image, both), their medians,
the longest run of near frames (``converged_frames`` of them capture), and the median commanded speed. A part
that timed out with its centroid rarely in band was not held centred (docs/autopilots.md has PX4 SIH's
case); one with the bands held but never for long enough flickered.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.report.runlog import read_jsonl


@dataclass(frozen=True)
class Episode:
    part: str
    duration_s: float
    captured: bool
    frames: int
    guided_frac: float
    area_in_band_frac: float
    area_error_p50_pct: float  # |A - A*| in % of A*
    centroid_in_band_frac: float
    offset_p50_pct: float  # % of the half-image
    near_frac: float
    longest_near_run: int  # consecutive frames in both bands (the mission's converged_frames captures)
    speed_p50_m_s: float
    vetoed_frac: float = 0.0  # frames in both bands that the keypoint check vetoed


def episodes(run_dir: str | Path, state: str = "PART_IBVS") -> list[Episode]:
    """The run's ``state`` episodes in order (a part entered twice, after a retry, is two episodes)."""
    run = Path(run_dir)
    ticks = read_jsonl(run / "ticks.jsonl")
    captured_at = [(e["t_s"], e.get("part")) for e in read_jsonl(run / "events.jsonl") if e.get("kind") == "part_captured"]
    groups: list[list[dict]] = []
    prev: dict | None = None
    for t in ticks:
        if t.get("state") == state:
            if prev is None or prev.get("state") != state or prev.get("part") != t.get("part"):
                groups.append([])
            groups[-1].append(t)
        elif prev is not None and prev.get("state") == state and t.get("servo"):
            groups[-1].append(t)  # the tick that converged: its line already says the next state
        prev = t
    return [_episode(g, captured_at) for g in groups]


def _episode(ticks: list[dict], captured_at) -> Episode:
    t0, t1, part = ticks[0]["t_s"], ticks[-1]["t_s"], ticks[0].get("part")
    by_frame = {t["servo"]["frame_index"]: t["servo"] for t in ticks if t.get("servo")}
    s = list(by_frame.values())
    speeds = [float(np.linalg.norm(t["cmd"][:3])) for t in ticks if t.get("cmd")]
    captured = any(p == part and t0 <= ts <= t1 + 1.0 for ts, p in captured_at)
    if not s:
        return Episode(part, t1 - t0, captured, 0, 0.0, 0.0, float("nan"), 0.0, float("nan"), 0.0, 0,
                       float(np.median(speeds)) if speeds else float("nan"))
    area_err = np.array([x["area_error_pct_of_target"] for x in s])
    offset = np.array([x["offset_pct"] for x in s])
    area_in = area_err < np.array([x["area_tol_pct"] for x in s])
    centred = offset < np.array([x["centroid_tol_pct"] for x in s])
    near = np.array([x["near"] for x in s])
    vetoed = np.array([bool(x.get("vetoed", False)) for x in s])  # absent in runs from before it was logged
    run = longest = 0
    for n in near:
        run = run + 1 if n else 0
        longest = max(longest, run)
    return Episode(part, t1 - t0, captured, len(s), float(np.mean([x["guided"] for x in s])), float(area_in.mean()),
                   float(np.median(area_err)), float(centred.mean()), float(np.median(offset)), float(near.mean()),
                   longest, float(np.median(speeds)) if speeds else float("nan"), float(vetoed.mean()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.report.servo_episodes", description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--state", default="PART_IBVS", choices=("PART_IBVS", "SIDE_IBVS"))
    args = ap.parse_args(argv)
    if not (Path(args.run_dir) / "ticks.jsonl").is_file():
        print(f"servo_episodes: {args.run_dir}: no ticks.jsonl (not a run folder)", file=sys.stderr)
        return 2
    for e in episodes(args.run_dir, args.state):
        if e.frames == 0:
            print(f"{e.part or '-':12s} {e.duration_s:5.1f} s  {'captured' if e.captured else 'missed  '}  no servo "
                  "records (a run from before they were logged, or no frame measured)")
            continue
        print(f"{e.part or '-':12s} {e.duration_s:5.1f} s  {'captured' if e.captured else 'missed  '}  {e.frames:4d} frames"
              f"  area in band {e.area_in_band_frac:4.2f} (p50 {e.area_error_p50_pct:5.1f} % of A*)"
              f"  centroid in band {e.centroid_in_band_frac:4.2f} (p50 {e.offset_p50_pct:5.1f} %)"
              f"  both {e.near_frac:4.2f}, longest run {e.longest_near_run}, vetoed {e.vetoed_frac:4.2f}"
              f"  guided {e.guided_frac:4.2f}"
              f"  speed p50 {e.speed_p50_m_s:.2f} m/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
