"""The evaluation's figures over runs: convergence with its 95 % interval, residual error, safety, time.

A part converges or not; the parts of one car are not independent (a bad pose induction loses
several at once), so the headline interval is a **bootstrap over runs** (cars x seeds, resampled
with replacement, 2000 times from a fixed seed: the same runs give the same interval). The
**Wilson** score interval over parts is given beside it: it assumes independent parts, so it is
narrower whenever failures cluster on a car.
"""

from __future__ import annotations

import math

import numpy as np

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """The Wilson score interval of a binomial proportion (None for n = 0)."""
    if n <= 0:
        return None
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_interval(converged: list[int], asked: list[int], resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float] | None:
    """The 2.5 and 97.5 percentiles of the pooled rate sum(converged) / sum(asked) over runs resampled
    with replacement (None without runs that ask for parts)."""
    c, a = np.asarray(converged, float), np.asarray(asked, float)
    keep = a > 0
    c, a = c[keep], a[keep]
    if len(a) == 0:
        return None
    idx = np.random.default_rng(seed).integers(0, len(a), size=(resamples, len(a)))
    rates = c[idx].sum(axis=1) / a[idx].sum(axis=1)
    lo, hi = np.percentile(rates, [2.5, 97.5])
    return float(lo), float(hi)


def part_kind(name: str) -> str:
    """``wheel_lf`` -> ``wheel``."""
    return name.split("_")[0]


def _error(p: dict) -> float:
    return abs(p["area_pct"] - p["area_target_pct"])


def aggregate(runs: list[dict]) -> dict:
    """Totals over runs: convergence rate and its intervals, residual error (a part never captured counts
    A = 0), collisions, closest approach, mission time, per part kind; ``runs`` as given."""
    parts = [p for r in runs for p in r.get("parts", [])]
    asked = len(parts)
    conv = sum(bool(p["converged"]) for p in parts)
    by_kind: dict[str, dict] = {}
    for p in parts:
        k = by_kind.setdefault(part_kind(p["name"]), {"parts": 0, "converged": 0, "errors": []})
        k["parts"] += 1
        k["converged"] += bool(p["converged"])
        k["errors"].append(_error(p))
    clearances = [r["min_clearance_m"] for r in runs if r.get("min_clearance_m") is not None]
    times = [r["mission_time_s"] for r in runs if "mission_time_s" in r]
    boot = bootstrap_interval([sum(bool(p["converged"]) for p in r.get("parts", [])) for r in runs],
                              [len(r.get("parts", [])) for r in runs])
    return {
        "convergence_rate": conv / asked if asked else 0.0, "converged": conv, "parts": asked,
        "convergence_ci95": list(boot) if boot else None,
        "convergence_ci95_method": f"bootstrap over runs ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED})",
        "convergence_ci95_wilson": list(wilson_interval(conv, asked)) if asked else None,
        "residual_error_pct": float(np.mean([_error(p) for p in parts])) if parts else None,
        "collisions": int(sum(r.get("collisions", 0) for r in runs)),
        "min_clearance_m": float(min(clearances)) if clearances else None,
        "completed_runs": sum(r["outcome"] == "completed" for r in runs),
        "crashed_runs": sum(bool(r.get("error")) for r in runs),
        "per_part_kind": {k: {"parts": v["parts"], "converged": v["converged"],
                              "convergence_rate": v["converged"] / v["parts"],
                              "convergence_ci95_wilson": list(wilson_interval(v["converged"], v["parts"])),
                              "residual_error_pct": float(np.mean(v["errors"]))} for k, v in by_kind.items()},
        "mission_time_s": float(np.median(times)) if times else None,
        "mean_mission_time_s": float(np.mean(times)) if times else None,
        "runs": runs,
    }
