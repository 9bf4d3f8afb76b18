"""The whole lockstep fault matrix, through the command's own code (app/faults/faults.py): every fault of
app/faults/fault_cases.py in every phase it is injected in, one test per case, each to end safe with its run
folder intact (`mavinspect faults --out DIR` runs the same cases and prints the table). The cases are
spread over the test workers one by one (tests/conftest.py), about 4 s of CPU each."""

import json

import pytest

from app.faults.fault_cases import all_cases
from app.faults.faults import run_case, run_matrix

pytestmark = pytest.mark.slow

CASES = [c.name for c in all_cases()]


@pytest.mark.parametrize("name", CASES)
def test_the_case_ends_safe_with_its_data_intact(name, tmp_path):
    row = run_case(next(c for c in all_cases() if c.name == name), str(tmp_path / "run"))
    assert row["safe"] and row["data_intact"], (row["outcome"], row["reason"], row.get("error"))
    assert not row["collisions"]
    events = [json.loads(line) for line in open(f"{row['run_dir']}/events.jsonl")]
    assert any(e["kind"] == "fault_injected" for e in events)


def test_the_matrix_writes_the_summary_contract(tmp_path):
    summary = run_matrix(tmp_path, "arming_refused", jobs=1, echo=lambda s: None)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["total"] == summary["total"] == 1 and saved["safe_count"] == 1
    for row in saved["cases"]:
        assert {"fault", "phase", "outcome", "safe", "time_to_safe_s", "min_clearance_m", "data_intact",
                "reason"} <= set(row)
    with pytest.raises(ValueError, match="already holds a fault matrix"):
        run_matrix(tmp_path, "arming_refused", jobs=1, echo=lambda s: None)
    with pytest.raises(ValueError, match="matches no case"):
        run_matrix(tmp_path / "none", "no_such_fault", jobs=1, echo=lambda s: None)


def test_the_table_has_at_least_sixty_cases_over_every_group_and_phase():
    from app.faults.fault_cases import PHASES

    cases = all_cases()
    assert len(cases) >= 60
    assert {c.fault.group for c in cases} == {"video", "perception", "control", "vehicle"}
    assert {c.phase for c in cases} == set(PHASES)
