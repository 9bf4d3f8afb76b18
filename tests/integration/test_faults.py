"""A representative subset of the fault matrix, through the command's own code (app/faults.py): one
fault of each group, in the phases where it bites hardest; every case must end safe, data intact."""

import json

import pytest

from app.faults import run_matrix

pytestmark = pytest.mark.slow



@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    import app.faults as faults

    chosen = ["video_stop_2s@PART_IBVS", "link_lost_0.5s@PART_IBVS", "state_raises@SIDE_PBVS",
              "telemetry_jump_5m@REVERSE_PBVS", "battery_low@STEREO_INIT", "arming_refused@TAKEOFF"]
    cases = [c for c in faults.select(None) if c.name in chosen]
    assert len(cases) == len(chosen)
    real_select = faults.select
    faults.select = lambda pattern: cases
    try:
        out = tmp_path_factory.mktemp("faults")
        return run_matrix(out, jobs=1, echo=lambda s: None), out
    finally:
        faults.select = real_select


def test_every_case_ends_safe_with_its_data_intact(matrix):
    summary, out = matrix
    unsafe = [(r["case"], r["outcome"], r["reason"]) for r in summary["cases"] if not (r["safe"] and r["data_intact"])]
    assert not unsafe
    assert summary["safe_count"] == summary["total"] == 6 and summary["collisions"] == 0


def test_the_summary_file_has_the_contract_fields(matrix):
    summary, out = matrix
    saved = json.loads((out / "summary.json").read_text())
    assert saved["total"] == summary["total"]
    for row in saved["cases"]:
        assert {"fault", "phase", "outcome", "safe", "time_to_safe_s", "min_clearance_m", "data_intact",
                "reason"} <= set(row)
        events = [json.loads(line) for line in open(f"{row['run_dir']}/events.jsonl")]
        assert any(e["kind"] == "fault_injected" for e in events)
