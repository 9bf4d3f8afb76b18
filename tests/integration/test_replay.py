"""Replay of a recorded flight (app/drivers/replay.py) and `mavinspect replay`.

The run folders are real (tests/recordings.py): the mission flown through the lockstep
runner with oracle perception and video; test_report.py builds its report from the same
recordings.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from app.cli.cli import main
from app.report.report_data import RunFolderError
from app.drivers.replay import replay_run
from mission.plan import load_mission

from recordings import recorded_copy

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def recorded_front(tmp_path_factory) -> Path:
    """suv_a's front (two headlights) flown to the landing, with video."""
    return recorded_copy(tmp_path_factory.mktemp("runs") / "front")


def _copy(src: Path, dst: Path, strip=()) -> Path:
    shutil.copytree(src, dst)
    if strip:
        ticks = [json.loads(l) for l in (dst / "ticks.jsonl").read_text().splitlines()]
        (dst / "ticks.jsonl").write_text("".join(
            json.dumps({k: v for k, v in t.items() if k not in strip}) + "\n" for t in ticks))
    for f in ("replay.json", "report.html"):
        (dst / f).unlink(missing_ok=True)
    return dst


def test_replay_with_the_recorded_frame_pairing_reproduces_the_flight(recorded_front, tmp_path):
    result = replay_run(recorded_front, perception="oracle", out_dir=tmp_path)
    assert result["ticks"] > 300
    assert result["frame_source"] == "ticks.frame_index" and result["vehicle_source"] == "ticks.vehicle"
    assert result["state_agreement"] >= 0.95
    assert result["replayed_captures"] == result["recorded_captures"] == ["headlight_l", "headlight_r"]
    assert json.loads((tmp_path / "replay.json").read_text())["ticks"] == result["ticks"]
    # the same tick core, safety filter included: what went to the vehicle is reproduced as well
    assert result["telemetry_source"] == "ticks.telemetry"
    assert result["commands_agree"] == result["ticks_with_command"] > 300
    assert result["filtered_commands_agree"] == result["filtered_ticks_with_command"] == result["ticks_with_command"]


def test_replay_without_pairing_fields_infers_them_and_still_agrees(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run", strip=("frame_index", "vehicle"))
    result = replay_run(run, perception="oracle")
    assert result["frame_source"] == "stamps" and result["vehicle_source"] == "inferred"
    assert result["state_agreement"] >= 0.95
    assert (run / "replay.json").is_file()


def test_a_perturbed_recording_is_reported_as_divergent(recorded_front, tmp_path):
    """Drift the recorded odometry 1.5 m east after induction (0.5 m/s: a step would be an odometry jump,
    which the mission aborts on): the replayed PBVS must diverge."""
    run = _copy(recorded_front, tmp_path / "run")
    lines = [json.loads(l) for l in (run / "ticks.jsonl").read_text().splitlines()]
    t_induced = next(t["t_s"] for t in lines if t["state"] == "SIDE_PBVS")
    for t in lines:
        if t["t_s"] > t_induced:
            t["pose_ned"][1] += min(1.5, 0.5 * (t["t_s"] - t_induced))
    (run / "ticks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in lines))
    result = replay_run(run, perception="oracle")
    assert result["first_divergence"] is not None
    assert result["first_divergence"]["t_s"] > t_induced
    assert result["command_max_abs_diff"][1] > 0.1


def test_frames_on_another_clock_replay_by_index_and_recorded_stamp(recorded_front, tmp_path):
    """A real-time runner maps the source's stamps onto its own clock: with each tick's frame_index and
    frame_stamp_s the replay does not depend on the video's clock; without frame_stamp_s it does."""
    run = _copy(recorded_front, tmp_path / "run")
    sidecar = run / "video.frames.jsonl"
    frames = [json.loads(line) for line in sidecar.read_text().splitlines()]
    sidecar.write_text("".join(json.dumps({**f, "stamp_s": f["stamp_s"] + 100.0}) + "\n" for f in frames))
    assert replay_run(run, perception="oracle")["state_agreement"] == 1.0
    run2 = _copy(run, tmp_path / "run2", strip=("frame_stamp_s",))
    assert replay_run(run2, perception="oracle")["state_agreement"] < 0.9


def test_oracle_replay_needs_recorded_truth(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run", strip=("truth_ned",))
    with pytest.raises(RunFolderError, match="truth_ned"):
        replay_run(run, perception="oracle")


def test_missing_video_is_named(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run")
    (run / "video.avi").unlink()
    with pytest.raises(RunFolderError, match="video.avi"):
        replay_run(run, perception="oracle")


def test_cli_replay_prints_a_summary_and_names_bad_folders(recorded_front, tmp_path, capsys):
    assert main(["replay", str(recorded_front), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "state agreement" in out and (tmp_path / "replay.json").is_file()
    assert main(["replay", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'untrained'}\n")
    assert main(["replay", str(recorded_front), "--perception", "cnn", "--perception-config", str(cfg),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no trained weights" in err and str(tmp_path / "untrained") in err


def test_replay_with_other_oracle_noise_says_so_and_diverges(recorded_front, tmp_path, capsys):
    """--oracle-drop 1: the same frames, but the oracle detects nothing, so nothing is captured."""
    assert main(["replay", str(recorded_front), "--out", str(tmp_path), "--oracle-drop", "1"]) == 0
    assert "the oracle's noise was changed" in capsys.readouterr().out
    result = json.loads((tmp_path / "replay.json").read_text())
    assert result["noise_overrides"] == {"drop_prob": 1.0}
    assert result["recorded_captures"] == ["headlight_l", "headlight_r"] and result["replayed_captures"] == []
    assert result["first_divergence"] is not None


def _logged(plan, cfg) -> dict:
    from app.report.runlog import to_jsonable

    return to_jsonable({"plan": plan, "config": cfg})


def test_the_mission_is_rebuilt_from_either_runners_config_layout():
    """app/drivers/lockstep.py logs mission.plan + mission.config; app/cli/mission_cmd.py mission_plan + mission."""
    from app.drivers.replay import mission_of

    plan, cfg = load_mission()
    plan = dataclasses.replace(plan, sides=tuple(dataclasses.replace(s, parts=s.parts[:1]) for s in plan.sides))
    cfg = dataclasses.replace(cfg, capture=dataclasses.replace(cfg.capture, hold_s=1.25))
    logged = _logged(plan, cfg)
    for layout in ({"mission": logged}, {"mission_plan": logged["plan"], "mission": logged["config"]}):
        p, c = mission_of(layout, "config.yaml")
        assert [len(s.parts) for s in p.sides] == [len(s.parts) for s in plan.sides]
        assert c.capture.hold_s == 1.25 and p.category is not None
    bad = {"mission": {**logged, "plan": {**logged["plan"], "sides": logged["plan"]["sides"][:1]}}}
    with pytest.raises(RunFolderError, match="config.yaml: mission: .*sides"):
        mission_of(bad, "config.yaml")
