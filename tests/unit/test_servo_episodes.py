"""`python -m app.report.servo_episodes`: a run's Part-IBVS episodes against the convergence bands."""

import json

import pytest

from app.report.servo_episodes import episodes, main


def _servo(i, area_err, offset, near, guided=False):
    return {"frame_index": i, "area_pct": 1.0, "target_area_pct": 1.0, "area_error_pct_of_target": area_err,
            "area_tol_pct": 3.0, "offset_pct": offset, "centroid_tol_pct": 5.0, "guided": guided, "near": near,
            "count": 0}


def _run(tmp_path):
    ticks = [{"t_s": 0.0, "state": "SIDE_PBVS", "part": None, "cmd": [0.5, 0, 0, 0]}]
    near = [False, True, True, False, True, True, True, True]
    for k, n in enumerate(near):  # headlight_l: two ticks per frame
        for j in range(2):
            ticks.append({"t_s": 1.0 + 0.1 * (2 * k + j), "state": "PART_IBVS", "part": "headlight_l",
                          "cmd": [0.0, 0.06, 0.08, 0.0], "servo": _servo(k, 1.0 if n else 9.0, 2.0 if n else 12.0, n)})
    ticks.append({"t_s": 2.6, "state": "CAPTURE", "part": "headlight_l", "cmd": [0.0, 0.0, 0.0, 0.0],
                  "servo": _servo(8, 1.0, 2.0, True)})  # the converging tick is logged in the next state
    ticks.append({"t_s": 3.0, "state": "REVERSE_PBVS", "part": "headlight_l", "cmd": [-0.3, 0, 0, 0]})
    ticks.append({"t_s": 4.0, "state": "PART_IBVS", "part": "headlight_r", "cmd": None, "servo": None})
    (tmp_path / "ticks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in ticks))
    (tmp_path / "events.jsonl").write_text(json.dumps({"t_s": 2.6, "kind": "part_captured", "part": "headlight_l"}) + "\n")
    return tmp_path


def test_each_episode_counts_its_frames_once_and_its_bands_and_longest_near_run(tmp_path):
    a, b = episodes(_run(tmp_path))
    assert (a.part, a.captured, a.frames, a.longest_near_run) == ("headlight_l", True, 9, 5)
    assert a.near_frac == pytest.approx(7 / 9) and a.centroid_in_band_frac == pytest.approx(7 / 9)
    assert a.speed_p50_m_s == pytest.approx(0.1)
    assert (b.part, b.captured, b.frames) == ("headlight_r", False, 0)


def test_the_command_prints_a_line_per_episode_and_refuses_a_folder_without_ticks(tmp_path, capsys):
    assert main([str(_run(tmp_path))]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and "longest run 5" in lines[0] and "no servo records" in lines[1]
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty")]) == 2
    assert "no ticks.jsonl" in capsys.readouterr().err
