"""A small subset of the real-time fault matrix (app/faults/faults_realtime.py), through the command's own code:
the real program in real time against its simulator child, one case of the field finding (a video that
never starts: no take-off), one of the app itself SIGKILLed (the autopilot lands alone, the run folder
still reads), one corrupt video case. Verdicts are on the simulator's truth and never on exact times, so
a loaded machine makes it slower, not wrong. The earliest phase of each (the whole matrix is `mavinspect
faults --realtime`); about 1.5 minutes."""

import json

import pytest

import app.faults.faults as faults
from app.faults.faults import run_matrix

CHOSEN = ["video_never_starts@TAKEOFF", "video_corrupt_2s@STEREO_INIT", "app_sigkill@SIDE_PBVS"]


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    cases = [c for c in faults.select(None, realtime=True) if c.name in CHOSEN]
    assert len(cases) == len(CHOSEN)
    real_select = faults.select
    faults.select = lambda pattern, realtime=False: cases
    try:
        out = tmp_path_factory.mktemp("faults_rt")
        return run_matrix(out, realtime=True, echo=lambda s: None), out
    finally:
        faults.select = real_select


def rows(matrix) -> dict:
    return {r["case"]: r for r in matrix[0]["cases"]}


def test_every_case_ends_safe_with_its_run_folder_readable(matrix):
    summary, out = matrix
    unsafe = [(r["case"], r["outcome"], r["reason"]) for r in summary["cases"] if not (r["safe"] and r["data_intact"])]
    assert not unsafe
    assert summary["safe_count"] == summary["total"] == len(CHOSEN) and summary["collisions"] == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["realtime"] is True
    for row in saved["cases"]:
        assert {"fault", "phase", "outcome", "safe", "time_to_safe_s", "min_clearance_m", "data_intact",
                "reason"} <= set(row)


def test_a_video_that_never_starts_is_never_armed(matrix):
    row = rows(matrix)["video_never_starts@TAKEOFF"]
    assert row["outcome"] == "stayed on the ground"
    assert row["run_outcome"].startswith("not flown: no video frame")
    states = [json.loads(line) for line in open(f"{row['run_dir']}/sim_state.jsonl")]
    assert states and not any(s["armed"] for s in states)


def test_a_killed_app_leaves_the_autopilot_to_land_and_a_readable_cut_run(matrix):
    row = rows(matrix)["app_sigkill@SIDE_PBVS"]
    assert row["outcome"] == "landed" and row["cut"].startswith("run cut (SIGKILL)")
    events = [json.loads(line) for line in open(f"{row['run_dir']}/sim_events.jsonl")]
    failsafes = [(e["reason"], e["action"]) for e in events if e["kind"] == "failsafe"]
    assert failsafes == [("offboard_loss", "hold"), ("datalink_loss", "land")]


def test_corrupt_frames_are_dropped_and_counted_not_the_end_of_the_flight(matrix):
    row = rows(matrix)["video_corrupt_2s@STEREO_INIT"]
    summary = json.loads(open(f"{row['run_dir']}/summary.json").read())
    assert summary["frames_bad"] > 0 and "runner error" not in summary["outcome"]
