"""The evaluation's figures, progress line and tables (app/evaluation/eval_stats.py, eval_progress.py, eval_tables.py)."""

import io

import pytest

from app.evaluation.eval_progress import Progress, RunTicker
from app.evaluation.eval_stats import aggregate, bootstrap_interval, wilson_interval
from app.evaluation.eval_tables import PAPER_TABLE6, table6_markdown, table7_markdown


def _run(car, converged, variant="nominal", time_s=100.0, clearance=0.3, error=None):
    names = ["wheel_lf", "wheel_lb", "mirror_l", "headlight_l"]
    parts = [{"name": n, "converged": c, "area_pct": (10.0 if n.startswith("wheel") else 1.0) if c else 0.0,
              "area_target_pct": 10.0 if n.startswith("wheel") else 1.0} for n, c in zip(names, converged)]
    r = {"car": car, "seed": 0, "variant": variant, "parts": parts, "outcome": "completed", "collisions": 0,
         "min_clearance_m": clearance, "mission_time_s": time_s}
    if error:
        r.update(error=error, outcome="aborted: RuntimeError: boom", parts=[])
    return r


def test_wilson_matches_the_textbook_values():
    lo, hi = wilson_interval(81, 96)
    assert lo == pytest.approx(0.7578, abs=1e-3) and hi == pytest.approx(0.9029, abs=1e-3)
    assert wilson_interval(0, 0) is None
    lo, hi = wilson_interval(96, 96)
    assert hi == 1.0 and 0.96 < lo < 0.97


def test_the_bootstrap_is_over_runs_deterministic_and_wider_when_failures_cluster():
    spread = bootstrap_interval([7] * 12, [8] * 12)
    clustered = bootstrap_interval([8] * 9 + [5] * 3, [8] * 12)  # the same 84 of 96, lost on three cars
    assert spread == bootstrap_interval([7] * 12, [8] * 12)
    assert spread[0] == spread[1] == pytest.approx(7 / 8)  # every run the same: no spread at all
    assert clustered[0] < 84 / 96 < clustered[1]
    assert bootstrap_interval([], []) is None


def test_aggregate_counts_a_missed_part_with_area_zero_and_gives_medians_and_kinds():
    runs = [_run("a", [True, True, False, True], time_s=100), _run("b", [True, True, True, True], time_s=300),
            _run("c", [True, False, True, True], time_s=120, clearance=0.2)]
    s = aggregate(runs)
    assert (s["converged"], s["parts"]) == (10, 12)
    assert s["residual_error_pct"] == pytest.approx((1.0 + 10.0) / 12)
    assert s["mission_time_s"] == 120 and s["min_clearance_m"] == 0.2
    assert s["per_part_kind"]["wheel"]["converged"] == 5 and s["per_part_kind"]["mirror"]["parts"] == 3
    lo, hi = s["convergence_ci95"]
    assert lo <= 10 / 12 <= hi and s["convergence_ci95_wilson"][0] < 10 / 12


def test_progress_prints_each_finished_run_with_the_running_convergence_and_the_time_left():
    now = [0.0]
    lines = []
    p = Progress(4, ["a-s0", "b-s0", "c-s0", "d-s0"], echo=lines.append, stream=io.StringIO(),
                 interactive=False, clock=lambda: now[0])
    ticker = RunTicker(1, p.update)
    ticker(0.0, "TAKEOFF", 0)
    ticker(1.0, "TAKEOFF", 0)  # throttled: same state, under 5 simulated seconds
    ticker(2.0, "STEREO_INIT", 0)
    assert p.live[1] == (2.0, "STEREO_INIT", 0)
    now[0] = 50.0
    p.finished(0, _run("a", [True, True, False, True], time_s=100.0))
    assert "a-s0: 3/4 parts" in lines[-1] and "1/4 runs" in lines[-1] and "75.0 % (3/4 parts)" in lines[-1]
    # 102 simulated s flown in 50 s; left: run b (100 - 2) and two more runs of 100 s
    assert p.seconds_left() == pytest.approx((98 + 200) / (102 / 50))
    p.finished(1, _run("b", [], error="Traceback ..."))
    assert "CRASHED b-s0" in lines[-1] and "the other runs go on" in lines[-1]
    assert "1 crashed" in p.line()


def test_progress_redraws_one_line_on_a_terminal():
    stream = io.StringIO()
    p = Progress(2, ["a-s0", "b-s0"], echo=lambda s: None, stream=stream, interactive=True, clock=lambda: 1.0)
    p.update((0, 10.0, "SIDE_PBVS", 0))
    assert stream.getvalue().startswith("\r[") and "a-s0 SIDE_PBVS 10s" in stream.getvalue()
    p.close()
    assert stream.getvalue().endswith("\n")


def test_tables_put_the_papers_figures_beside_each_variant():
    runs = [_run("a", [True, True, False, True]), _run("a", [True, True, True, True], variant="wind")]
    summary = {"runs": runs, "perception": "oracle", "cars": ["a"], "seeds": [0], "finished_utc": "t",
               "variants": {"nominal": aggregate(runs[:1]), "wind": aggregate(runs[1:])}}
    t6 = table6_markdown(summary, "mavinspect eval --out X")
    for method, err, conv in PAPER_TABLE6:
        assert f"{method} | {err:.4f} | {conv:.2f}" in t6
    assert "| Ours: nominal | " in t6 and "| 75.00 |" in t6 and "| Ours: wind |" in t6 and "`mavinspect eval --out X`" in t6
    t7 = table7_markdown(summary, "cmd")
    assert "## nominal" in t7 and "## wind" in t7
    row = next(line for line in t7.splitlines() if line.startswith("| a s0") and "-" in line)
    assert row.split("|")[7].strip() == "-"  # L-mirror of the nominal run did not converge
    assert "113/128" in t7
