"""The fault matrix's case table, its --only filter and its printed table (`mavinspect faults`)."""

import pytest

from app.cli.cli import main
from app.faults.fault_cases import FAULTS, PHASES, all_cases
from app.faults.faults import format_table, select


def test_the_table_has_at_least_60_cases_with_unique_names_in_known_phases():
    cases = all_cases()
    assert len(cases) >= 60
    assert len({c.name for c in cases}) == len(cases)
    assert all(c.phase in PHASES for c in cases)
    assert {f.name for f in FAULTS} >= {"video_stop_2s", "link_lost_5s", "step_hangs_10s", "battery_critical"}
    for phase in PHASES:  # every phase meets faults of several groups
        assert len({c.fault.group for c in cases if c.phase == phase}) >= 2


def test_only_takes_a_glob_or_a_word_and_names_a_bad_pattern():
    assert {c.phase for c in select("video_stop*@PART_IBVS")} == {"PART_IBVS"}
    assert {c.fault.name for c in select("link")} == {"link_lost_0.5s", "link_lost_5s"}
    assert len(select(None)) == len(all_cases())
    with pytest.raises(ValueError, match="--only 'nope': matches no case"):
        select("nope")


def test_the_printed_table_has_a_row_per_case_and_says_why_one_is_unsafe():
    rows = [{"fault": "no_car", "phase": "PART_IBVS", "outcome": "resumed", "safe": True, "time_to_safe_s": 0.5,
             "min_clearance_m": 0.4, "data_intact": True, "reason": ""},
            {"fault": "link_lost_5s", "phase": "TAKEOFF", "outcome": "flying", "safe": False, "time_to_safe_s": None,
             "min_clearance_m": None, "data_intact": False, "reason": "ended flying"}]
    text = format_table({"cases": rows, "total": 2, "safe_count": 1, "data_intact_count": 1, "collisions": 0,
                         "wall_time_s": 3.0})
    assert "no_car" in text and "0.50 s" in text and "why: ended flying" in text and "LOST" in text
    assert text.splitlines()[-1].startswith("1/2 safe, 1/2 data intact, 0 collision(s)")


def test_the_realtime_cases_are_named_fault_at_phase_and_selected_apart_from_the_lockstep_ones():
    names = [c.name for c in select(None, realtime=True)]
    assert "video_never_starts@TAKEOFF" in names and "app_sigkill@PART_IBVS" in names
    assert {f"sig{s}@{p}" for s in ("int", "term") for p in PHASES} <= set(names)
    assert len(names) == len(set(names))
    assert [c.name for c in select("sigint_twice", realtime=True)] == ["sigint_twice@PART_IBVS"]


def test_a_bad_realtime_only_is_one_line_and_flies_nothing(tmp_path, capsys):
    assert main(["faults", "--out", str(tmp_path), "--realtime", "--only", "nope"]) == 2
    assert capsys.readouterr().err.strip().startswith("mavinspect: error: --only 'nope'")
    assert not (tmp_path / "summary.json").exists()


def test_a_bad_only_is_one_line(tmp_path, capsys):
    assert main(["faults", "--out", str(tmp_path), "--only", "nope"]) == 2
    assert capsys.readouterr().err.strip().startswith("mavinspect: error: --only 'nope'")
