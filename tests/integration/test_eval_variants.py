"""``mavinspect eval --condition/--ablation``: variants flown side by side in a process pool, their
figures per variant with intervals, the tables beside the paper's, and a crash that stops nothing."""

import json

import pytest

import app.evaluation.eval as eval_mod
from app.evaluation.eval import run_eval
from app.report.runlog import read_jsonl

pytestmark = pytest.mark.slow  # five lockstep flights of 45 simulated seconds each (take-off to the first
#   headlight: what the variants change is in there), ~40 s on 2 quiet cores

MAX_TIME_S = 45.0
TINY = {"width_px": 160, "height_px": 120, "fx_px": 80.0, "fy_px": 80.0, "cx_px": 80.0, "cy_px": 60.0,
        "rate_hz": 10.0}


@pytest.fixture(scope="module")
def variant_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("variants")
    lines = []
    summary = run_eval(out, cars=["suv_a"], seeds=[0], jobs=2, sides=("front",), camera=TINY, max_time_s=MAX_TIME_S,
                       conditions=["nominal", "focal5"], ablations=["no-side-ibvs"], echo=lines.append,
                       command="mavinspect eval --test")
    return out, summary, lines


def test_every_variant_is_flown_into_its_own_folder_and_scored(variant_eval):
    out, summary, _ = variant_eval
    names = ["nominal", "focal5", "nominal+no-side-ibvs", "focal5+no-side-ibvs"]
    assert list(summary["variants"]) == names
    assert [r["variant"] for r in summary["runs"]] == names  # the jobs' order, whatever finished first
    assert summary["runs"][0]["run_dir"] == str(out / "suv_a-s0")
    for name, run in zip(names[1:], summary["runs"][1:]):
        assert run["run_dir"] == str(out / name / "suv_a-s0")
    for name, g in summary["variants"].items():
        assert g["parts"] == 2 and g["collisions"] == 0 and g["convergence_ci95"] is not None
        assert g["mission_time_s"] > 0 and set(g["per_part_kind"]) == {"headlight"}
    for run in summary["runs"]:  # each flew its variant into Part-IBVS
        assert "PART_IBVS" in {t["state"] for t in read_jsonl(run["run_dir"] + "/ticks.jsonl")}
        assert g["condition"] == name.split("+")[0]
    assert summary["variant"] == "nominal" and summary["parts"] == 2  # the top level is the first variant's
    config = json.loads((out / "focal5+no-side-ibvs" / "suv_a-s0" / "run.json").read_text())
    assert config["mode"] == "lockstep"
    # the shipped mission sets no side's car-mask target: side IBVS never runs, and the ablation says so
    for run in ("suv_a-s0", "nominal+no-side-ibvs/suv_a-s0"):
        assert "SIDE_IBVS" not in {t["state"] for t in read_jsonl(out / run / "ticks.jsonl")}
    assert "car_mask_target" in summary["inert_ablations"]["no-side-ibvs"]


def test_the_tables_and_the_progress_are_written(variant_eval):
    out, summary, lines = variant_eval
    t6 = (out / "table6.md").read_text()
    assert "With Bayesian fusion | 0.2625 | 88.54" in t6 and "| Ours: focal5+no-side-ibvs |" in t6
    assert "`mavinspect eval --test`" in t6
    assert "## nominal+no-side-ibvs" in (out / "table7.md").read_text()
    done = [line for line in lines if "runs, converged" in line]
    assert len(done) == 4 and "4/4 runs" in done[-1] and "done" in done[-1]
    assert lines[0].startswith("note: --ablation no-side-ibvs: the mission gives no side a car_mask_target")
    assert lines[1].startswith("mavinspect eval: 4 runs (1 cars x 1 seeds x 4 variants")


def test_a_variant_flies_the_same_whatever_the_number_of_jobs(variant_eval, tmp_path):
    _, summary, _ = variant_eval
    again = run_eval(tmp_path / "one", cars=["suv_a"], seeds=[0], jobs=1, sides=("front",), camera=TINY,
                     max_time_s=MAX_TIME_S, conditions=["focal5"], echo=lambda s: None)
    a, b = summary["runs"][1], again["runs"][0]
    assert [(p["name"], p["converged"], p["area_pct"]) for p in a["parts"]] == \
        [(p["name"], p["converged"], p["area_pct"]) for p in b["parts"]]
    assert a["mission_time_s"] == b["mission_time_s"]
    # tick for tick the same flight: states, true poses and commands
    ticks = [[(t["state"], t["truth_ned"], t["cmd"]) for t in read_jsonl(r["run_dir"] + "/ticks.jsonl")] for r in (a, b)]
    assert len(ticks[0]) > 100 and ticks[0] == ticks[1]


def test_a_run_that_crashes_is_reported_and_the_others_go_on(tmp_path, monkeypatch):
    real = eval_mod.run_job

    def flaky(job):
        if job.index == 0:
            import app.drivers.lockstep

            monkeypatch.setattr(app.drivers.lockstep, "run_lockstep", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom")))
        else:
            monkeypatch.undo()
        return real(job)

    monkeypatch.setattr(eval_mod, "run_job", flaky)
    lines = []
    summary = run_eval(tmp_path / "crash", cars=["suv_a", "sedan"], seeds=[0], jobs=1, sides=("front",),
                       camera=TINY, max_time_s=1.0, echo=lines.append)
    assert summary["crashed_runs"] == 1 and "boom" in summary["runs"][0]["error"]
    assert summary["runs"][1]["outcome"].startswith("aborted: max_time_s")  # flown, cut short by --max-time 1
    assert any("CRASHED suv_a-s0: aborted: RuntimeError: boom" in line for line in lines)


def test_sigterm_stops_the_evaluation_and_its_workers(tmp_path):
    """A SIGTERM to `mavinspect eval` ends its pool's workers too (no orphan flies on)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "eval", "--out", str(tmp_path / "ev"), "--cars", "suv_a",
                             "sedan", "--jobs", "2", "--camera-size", "small", "--max-time", "300"],
                            cwd=os.getcwd(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(tmp_path.glob("ev/*/run.json")):
            time.sleep(0.5)
        assert list(tmp_path.glob("ev/*/run.json")), "no run started"
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert children
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) != 0
        time.sleep(2)
        alive = [c for c in children if os.path.exists(f"/proc/{c}") and
                 "zombie" not in open(f"/proc/{c}/status").read().lower()]
        assert not alive, f"workers left running: {alive}"
        assert not (tmp_path / "ev" / "summary.json").exists()
    finally:
        if proc.poll() is None:
            proc.kill()
