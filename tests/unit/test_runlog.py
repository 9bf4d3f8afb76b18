"""The run-folder contract (issue 3, "The run folder"): run.json complete false -> true,
append-only flushed JSONL, captures, atomic summary, abort marking."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.report.runlog import RunFolder, read_jsonl, read_run


def make(tmp_path, **kw):
    return RunFolder(tmp_path / "run", mode="lockstep", car="suv_a", seed=3, perception="oracle",
                     config={"sim": {"rate_hz": 30.0}, "arr": np.arange(3)}, argv=["mavinspect", "eval"], **kw)


def test_run_json_is_written_first_incomplete_then_complete(tmp_path):
    run = make(tmp_path)
    first = read_run(run.path)
    assert first["complete"] is False and first["cut_short"] is True
    assert first["car"] == "suv_a" and first["seed"] == 3 and first["mode"] == "lockstep"
    assert "started_utc" in first and first["command_line"] == ["mavinspect", "eval"]
    assert (run.path / "config.yaml").read_text().startswith("sim:")
    run.finish("completed")
    done = read_run(run.path)
    assert done["complete"] is True and done["outcome"] == "completed" and "finished_utc" in done
    assert not list(run.path.glob("*.tmp"))


def test_events_and_ticks_are_flushed_per_line_and_append_only(tmp_path):
    run = make(tmp_path)
    run.event({"t_s": 0.5, "kind": "takeoff"})
    assert read_jsonl(run.path / "events.jsonl") == [{"t_s": 0.5, "kind": "takeoff"}]  # before close
    run.event({"t_s": 1.0, "kind": "collision", "depth_m": np.float64(0.01), "bad": float("nan")})
    run.tick({"t_s": 1.0, "state": "PBVS", "pose_ned": np.array([1.0, 2.0, -1.0, 0.1])})
    lines = read_jsonl(run.path / "events.jsonl")
    assert [e["kind"] for e in lines] == ["takeoff", "collision"] and lines[1]["bad"] is None
    assert read_jsonl(run.path / "ticks.jsonl")[0]["pose_ned"] == [1.0, 2.0, -1.0, 0.1]
    with pytest.raises(ValueError, match="kind"):
        run.event({"t_s": 2.0})
    run.finish("completed")


def test_capture_writes_image_mask_and_metadata(tmp_path):
    run = make(tmp_path)
    rgb = np.zeros((24, 32, 3), np.uint8)
    rgb[..., 0] = 200
    mask = np.zeros((24, 32), bool)
    mask[5:10, 5:12] = True
    path = run.capture("wheel_fl", rgb, mask, {"t_s": 3.0, "area_pct": 4.5})
    assert path.name == "01_wheel_fl.png"
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, rgb)
    m = cv2.imread(str(path.with_name("01_wheel_fl_mask.png")), cv2.IMREAD_GRAYSCALE)
    assert set(np.unique(m)) == {0, 255} and (m == 255).sum() == mask.sum()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["area_pct"] == 4.5 and meta["image"] == "captures/01_wheel_fl.png"
    assert run.capture("mirror_l", rgb, None, {}).name == "02_mirror_l.png"
    run.finish("completed")


def test_an_escaping_exception_marks_the_run_aborted(tmp_path):
    with pytest.raises(RuntimeError):
        with make(tmp_path) as run:
            run.event({"t_s": 4.0, "kind": "start"})
            raise RuntimeError("link lost")
    done = read_run(run.path)
    assert done["complete"] is True and done["outcome"] == "aborted: RuntimeError: link lost"
    kinds = [e["kind"] for e in read_jsonl(run.path / "events.jsonl")]
    assert kinds == ["start", "runner_exception"]


def test_summary_is_atomic_and_a_second_run_in_the_same_folder_is_refused(tmp_path):
    with make(tmp_path) as run:
        run.write_summary({"outcome": "completed", "parts": [], "min_clearance_m": float("inf")})
    assert json.loads((run.path / "summary.json").read_text())["min_clearance_m"] is None
    assert read_run(run.path)["outcome"] == "completed"
    with pytest.raises(ValueError, match="already holds a run"):
        make(tmp_path)


def test_video_records_frames_with_stamps(tmp_path):
    from app.video.video import Frame

    run = make(tmp_path)
    rec = run.open_video(10.0, (32, 24))
    for i in range(3):
        rec.write(Frame(np.full((24, 32, 3), 40 * i, np.uint8), 0.1 * i, i))
    run.finish("completed")
    assert len(read_jsonl(run.path / "video.frames.jsonl")) == 3 and (run.path / "video.avi").stat().st_size > 0


def test_a_bad_mode_is_refused(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        RunFolder(tmp_path / "x", mode="fast", car="c", seed=0, perception="oracle")


def test_a_killed_runs_folder_is_readable_and_its_report_marked_incomplete(tmp_path):
    """What the real-time fault matrix checks after SIGKILLing the app (app/faults/fault_verdict_realtime.py)."""
    from app.faults.fault_verdict_realtime import run_folder_readable

    run = make(tmp_path)
    run.event({"t_s": 0.5, "kind": "takeoff"})
    run.tick({"t_s": 0.5, "state": "TAKEOFF", "pose_ned": [0.0, 0.0, -0.5, 0.0]})
    with open(run.path / "ticks.jsonl", "a") as f:  # the kill came while a line was written
        f.write('{"t_s": 0.55, "sta')
    ok, problem, cut = run_folder_readable(run.path, killed=True)
    assert ok and problem is None
    assert "torn last line of ticks.jsonl" in cut and "report marked incomplete" in cut
    assert 'id="incomplete"' in (run.path / "report.html").read_text()
    (run.path / "events.jsonl").write_text('{"t_s": 0.5, "kind": "takeoff"}\n{"t_s": 0.\n{"t_s": 1.0}\n')
    ok, problem, _ = run_folder_readable(run.path, killed=True)
    assert not ok and problem == "events.jsonl line 2 does not parse"
