"""The oracle's noise on the command line (``--oracle-noise PX``, ``--oracle-drop P``, ``--oracle-latency S``):
bad values are one line naming the option (exit 2); good ones reach ``perception.oracle.OracleNoise``
of every lockstep run of ``mavinspect eval`` (its config.yaml and its behaviour: the mission gets each
frame's detections the latency later); ``mavinspect sim`` hands them to the real-time command."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from app.cli.cli import build_parser, main, oracle_overrides
from app.drivers.lockstep import run_lockstep
from config import load_sim_config
from perception.oracle import OracleNoise

TINY = ["--camera-size", "small", "--camera-rate", "10"]


@pytest.mark.parametrize("args, option", [
    (["eval", "--out", "x", "--oracle-noise", "abc"], "--oracle-noise"),
    (["eval", "--out", "x", "--oracle-noise=-1"], "--oracle-noise"),
    (["eval", "--out", "x", "--oracle-drop", "1.5"], "--oracle-drop"),
    (["eval", "--out", "x", "--oracle-latency", "inf"], "--oracle-latency"),
    (["sim", "--oracle-drop", "nan"], "--oracle-drop"),
    (["sim", "--perception", "cnn", "--oracle-noise", "2"], "--oracle-noise"),
    (["replay", "nowhere", "--oracle-drop", "-0.1"], "--oracle-drop"),
    (["replay", "nowhere", "--perception", "cnn", "--oracle-noise", "1"], "--oracle-noise"),
])
def test_a_bad_oracle_value_is_one_line_naming_the_option(capsys, tmp_path, monkeypatch, args, option):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mavinspect: error: {option}:") and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()  # refused before anything ran


def test_the_options_map_onto_the_oracle_noise():
    args = build_parser().parse_args(["eval", "--out", "x", "--oracle-noise", "1.5", "--oracle-drop", "0.25",
                                      "--oracle-latency", "0.1"])
    assert oracle_overrides(args) == {"keypoint_px_std": 1.5, "drop_prob": 0.25, "latency_s": 0.1}
    assert OracleNoise(**oracle_overrides(args)) == OracleNoise(keypoint_px_std=1.5, drop_prob=0.25, latency_s=0.1)
    assert oracle_overrides(build_parser().parse_args(["eval", "--out", "x"])) == {}
    with pytest.raises(SystemExit):  # replay gives the mission the frames the runner gave: no latency to add
        build_parser().parse_args(["replay", "run", "--oracle-latency", "0.1"])


def test_sim_passes_the_noise_on_only_where_the_real_time_command_takes_it(monkeypatch, capsys):
    from app.cli import mission_cmd

    seen = {}

    def cmd_sim(args) -> int:
        seen["noise"] = args.oracle_noise
        return 0

    monkeypatch.setattr(mission_cmd, "cmd_sim", cmd_sim)
    monkeypatch.setattr(mission_cmd, "perception_factory", lambda name, truth_url: None)
    assert main(["sim", "--oracle-noise", "2"]) == 2
    assert "--oracle-noise: the real-time `mavinspect sim` does not pass" in capsys.readouterr().err
    monkeypatch.setattr(mission_cmd, "perception_factory", lambda name, truth_url, noise=None: None)
    assert main(["sim", "--oracle-noise", "2", "--oracle-latency", "0.05"]) == 0
    assert seen["noise"] == OracleNoise(keypoint_px_std=2.0, latency_s=0.05)
    seen.clear()
    main(["sim"])
    assert "noise" in seen and seen["noise"] is None  # nothing given: the command's own default


def _stamp_delays_s(run: Path) -> list[float]:
    """For each tick given a frame: its time minus that frame's capture stamp."""
    ticks = [json.loads(line) for line in (run / "ticks.jsonl").read_text().splitlines()]
    return [t["t_s"] - t["frame_stamp_s"] for t in ticks if t.get("frame_stamp_s") is not None]


def test_eval_flies_every_run_with_the_noise_given(tmp_path, capsys):
    out = tmp_path / "eval"
    # 8 simulated seconds are not a whole mission: the run ends at max_time_s, so eval exits 1
    assert main(["eval", "--out", str(out), "--cars", "suv_a", "--jobs", "1", "--sides", "front", *TINY,
                 "--max-time", "8", "--oracle-noise", "1.5", "--oracle-drop", "0.1", "--oracle-latency", "0.2"]) == 1
    assert "oracle noise: keypoint_px_std 1.5, drop_prob 0.1, latency_s 0.2" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["oracle_noise"] == {"keypoint_px_std": 1.5, "mask_erode_dilate_px": 0, "drop_prob": 0.1,
                                       "part_drop_prob": 0.0, "latency_s": 0.2}
    logged = yaml.safe_load((out / "suv_a-s0" / "config.yaml").read_text())["perception"]["noise"]
    assert {k: logged[k] for k in ("keypoint_px_std", "drop_prob", "latency_s")} == {
        "keypoint_px_std": 1.5, "drop_prob": 0.1, "latency_s": 0.2}
    camera_latency_s = load_sim_config().camera.latency_s
    late = _stamp_delays_s(out / "suv_a-s0")
    assert len(late) > 20 and min(late) >= camera_latency_s + 0.2 - 1e-9
    base = tmp_path / "base"  # the same flight without the oracle's latency gets its frames sooner
    run_lockstep("suv_a", 0, out_dir=base, max_time_s=8.0, sides=("front",), camera=cli_camera())
    assert min(_stamp_delays_s(base)) < camera_latency_s + 0.1


def cli_camera() -> dict:
    from app.evaluation.eval import camera_overrides

    return camera_overrides("small", 10.0)



def test_eval_flies_the_mission_file_given_and_names_a_bad_one(tmp_path, capsys):
    """`eval --mission FILE`: a copy of the shipped mission with one setting changed measures that setting."""
    from config import config_path

    doc = yaml.safe_load(config_path("missions/car_inspection.yaml").read_text())
    doc["config"]["induction"]["face_stretch"] = [0.5, 1.6]
    mission = tmp_path / "wide_faces.yaml"
    mission.write_text(yaml.safe_dump(doc))
    out = tmp_path / "eval"
    assert main(["eval", "--out", str(out), "--cars", "suv_a", "--jobs", "1", "--sides", "front", *TINY,
                 "--max-time", "3", "--mission", str(mission)]) == 1  # 3 s: cut short, exit 1
    logged = yaml.safe_load((out / "suv_a-s0" / "config.yaml").read_text())["mission"]
    assert logged["file"] == str(mission) and logged["config"]["induction"]["face_stretch"] == [0.5, 1.6]
    doc["config"]["induction"]["face_stretch"] = [1.2, 1.6]
    mission.write_text(yaml.safe_dump(doc))
    capsys.readouterr()
    assert main(["eval", "--out", str(tmp_path / "bad"), "--cars", "suv_a", "--mission", str(mission)]) == 2
    err = capsys.readouterr().err
    assert str(mission) in err and "config.induction" in err and "face_stretch" in err and "\n" == err[-1]
    assert not (tmp_path / "bad" / "summary.json").exists()
