"""Where the real autopilots' SITL builds are found (sitl/autopilot/autopilot_builds.py), the repair of a PX4 copy that lost
its symlinks (sitl/autopilot/px4_build.py), and `mavinspect autopilot start`'s one-line error when the build is absent."""

import os

import pytest

from app.cli.autopilot_cmd import fly_command
from sitl.autopilot.autopilot_builds import BUILDS, ROOT, locate
from sitl.autopilot.px4_build import module_stubs_broken, runnable_folder


def fake_build(folder, executables=("run",)):
    for exe in executables:
        path = folder / exe
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("#!/bin/sh\n")
        path.chmod(0o755)
    return folder


@pytest.mark.parametrize("name", sorted(BUILDS))
def test_the_variable_wins_and_a_relative_one_counts_from_the_repository(tmp_path, monkeypatch, name):
    build = BUILDS[name]
    folder = fake_build(tmp_path / "build", build.executables)
    monkeypatch.setenv(build.env_var, str(folder))
    assert locate(name) == (folder.resolve(), "")
    monkeypatch.setenv(build.env_var, os.path.relpath(folder, ROOT))
    assert locate(name, use_default=False) == (folder.resolve(), "")


@pytest.mark.parametrize("name", sorted(BUILDS))
def test_an_absent_build_is_one_line_naming_the_path_and_the_variable(tmp_path, monkeypatch, name):
    build = BUILDS[name]
    monkeypatch.setenv(build.env_var, str(tmp_path / "nowhere"))
    folder, why = locate(name)
    assert folder is None and str(tmp_path / "nowhere") in why and build.env_var in why and "\n" not in why
    monkeypatch.delenv(build.env_var)
    assert locate(name, use_default=False) == (None, f"{build.env_var} is not set: {build.skip_hint()}")  # the tests'
    folder, why = locate(name)  # the command's default, ../shared/autopilots/<folder>: named when absent
    assert folder is not None or (build.env_var in why and str((ROOT / build.default_dir).resolve()) in why), why


def test_mavinspect_autopilot_start_refuses_an_absent_build_before_starting_anything(tmp_path, monkeypatch, capsys):
    from app.cli.cli import main

    monkeypatch.setenv("MAVINSPECT_PX4_SITL", str(tmp_path / "nowhere"))
    assert main(["autopilot", "start", "px4-sih", "--dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mavinspect: error: MAVINSPECT_PX4_SITL=") and str(tmp_path / "nowhere") in err, err
    assert "\n" not in err and not (tmp_path / "run").exists()


def test_a_px4_copy_whose_module_stubs_lost_their_symlinks_runs_from_a_repaired_copy(tmp_path):
    build = fake_build(tmp_path / "px4", ("run", "bin/px4"))
    (build / "etc").mkdir()
    for stub in ("px4-commander", "px4-ekf2"):
        (build / "bin" / stub).write_text("px4")  # what a copy without symlinks leaves: 3-byte text files
    (build / "bin" / "px4-alias.sh").write_text("# aliases\n")
    assert module_stubs_broken(build)
    for _ in range(2):  # a second start rebuilds the scratch copy
        fixed = runnable_folder(build, tmp_path / "work-build")
        assert fixed == tmp_path / "work-build" and not module_stubs_broken(fixed)
        assert os.readlink(fixed / "bin" / "px4-ekf2") == "px4" and (fixed / "run").resolve() == build / "run"
    assert runnable_folder(fixed, tmp_path / "unused") == fixed  # a working build runs from where it is


def test_the_printed_fly_command_names_the_builds_fly_config():
    px4 = fly_command("px4-sih", 8600)
    assert "--video http://127.0.0.1:8600/video --mjpeg --config " in px4 and px4.endswith("config/fly/px4_sitl.yaml")
    assert fly_command("ardupilot", 8554).startswith("mavinspect fly --connect udpin://0.0.0.0:14540 ")
    assert fly_command("ardupilot", 8554).endswith("config/fly/ardupilot_sitl.yaml")


def test_autopilot_start_serves_follows_ground_truth_for_a_scored_dry_run(tmp_path):
    """`autopilot start` runs follow with its truth stream, so `fly --truth URL` can score the captures (and
    fly the oracle) through the real autopilot, as `mavinspect sim` does on the built-in simulator."""
    from types import SimpleNamespace

    from app.cli.autopilot_cmd import _follow_child

    args = SimpleNamespace(car="sedan", car_at="7,0,0", video_port=8600, seed=3, truth_port=8601, config=None)
    cmd = _follow_child(args, tmp_path / "follow.log").cmd
    assert cmd[cmd.index("--truth") + 1] == "8601" and cmd[cmd.index("--seed") + 1] == "3"
    assert cmd[cmd.index("--events") + 1] == str(tmp_path / "follow_events.jsonl")  # for fly --truth-events


def test_px4_gets_the_sitl_estimator_parameters_and_the_callers_own_win(tmp_path):
    from sitl.autopilot.px4_build import SIH_ESTIMATOR_PARAMS, Px4Sitl

    env = Px4Sitl(tmp_path, tmp_path / "wd").environment({"PATH": "/bin"})
    assert env["PATH"] == "/bin"
    assert {k: float(v) for k, v in env.items() if k.startswith("PX4_PARAM_")} == \
        {f"PX4_PARAM_{k}": v for k, v in SIH_ESTIMATOR_PARAMS.items()}
    mine = Px4Sitl(tmp_path, tmp_path / "wd").environment({"PX4_PARAM_EKF2_GYR_NOISE": "0.02"})
    assert mine["PX4_PARAM_EKF2_GYR_NOISE"] == "0.02"  # a user's own setting is kept
    assert not any(k.startswith("PX4_PARAM_") for k in Px4Sitl(tmp_path, tmp_path / "wd", {}).environment({}))


def test_the_hover_probe_averages_each_second_and_refuses_a_bad_param():
    from sitl.autopilot.px4_hover_probe import hold_figures, parse_params

    rows = [(t / 10, 0.3 if t < 10 else -0.3, 0.0, 0.0, 0.1) for t in range(20)]  # 1 s at +0.3, 1 s at -0.3
    fig = hold_figures(rows, 0.0, 2.0)
    assert fig["truth_n"] == pytest.approx(0.3) and fig["truth_e"] == 0.0 and fig["estimate_e"] == pytest.approx(0.1)
    assert fig["error_e"] == pytest.approx(0.1) and fig["seconds"] == 2.0
    assert parse_params(["EKF2_GYR_NOISE=0.2"]) == {"EKF2_GYR_NOISE": 0.2}
    with pytest.raises(SystemExit, match="EKF2_GYR_NOISE"):
        parse_params(["EKF2_GYR_NOISE"])


def test_the_probe_times_a_step_along_the_heading():
    import math

    from sitl.autopilot.px4_hover_probe import step_figures

    # heading east (yaw 90 deg): the east velocity ramps 0 -> 0.3 over 2 s, then holds
    rows = [(t / 10, 0.0, min(0.3, 0.015 * t), 0.0, 0.0) for t in range(80)]
    fig = step_figures(rows, 0.0, 8.0, math.pi / 2, 0.3)
    assert fig["rise_90_s"] == pytest.approx(1.8) and fig["second_half_mean"] == pytest.approx(0.3)
    assert step_figures(rows, 0.0, 8.0, 0.0, 0.3)["rise_90_s"] == math.inf  # nothing along north
