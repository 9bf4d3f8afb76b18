"""`mavinspect fly`'s config: the simulator's margins by default, a template that refuses to fly until its
placeholders are set, and margins the mission cannot meet refused, each in one line naming file and key."""

import dataclasses

import pytest

from app.cli.fly_config import (DEFAULTS_SOURCE, FlyConfig, check_flyable, closest_planned_approach, load_fly_config,
                                mission_config_for)
from app.drivers.lockstep import default_safety
from config import ConfigError, config_path, load_sim_config
from mission.plan import load_mission

TEMPLATE = config_path("fly/real_drone_template.yaml")

OPENCV_CALIBRATION = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 410.5, 0., 318.2, 0., 411.0, 241.7, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.28, 0.07, 0.001, -0.0005, 0. ]
"""


@pytest.fixture(scope="module")
def mission():
    return load_mission(None)


def write(tmp_path, text, name="fly.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(cfg, source, mission) -> ConfigError:
    with pytest.raises(ConfigError) as err:
        check_flyable(cfg, str(source), *mission)
    assert "\n" not in str(err.value)  # one line
    assert str(err.value).startswith(f"{source}: {err.value.key}: "), str(err.value)
    return err.value


def test_the_fly_defaults_are_the_simulators_cnn_margins(mission):
    cnn = default_safety(load_sim_config(), "cnn")  # the lockstep evaluation's CNN flights
    for cfg in (FlyConfig(), load_fly_config(None)):
        assert cfg.safety == cnn
        assert (cfg.safety.min_clearance_m, cfg.safety.drone_radius_m, cfg.safety.min_height_m) == (0.25, 0.3, 0.05)
    check_flyable(FlyConfig(), DEFAULTS_SOURCE, *mission)  # the defaults fly


def test_a_partial_safety_section_keeps_the_other_fly_defaults(tmp_path):
    cfg = load_fly_config(write(tmp_path, "safety:\n  max_speed_m_s: 0.5\n  max_height_m: 0.3\n"))
    assert cfg.safety.max_speed_m_s == 0.5 and cfg.safety.max_height_m == 0.3
    assert (cfg.safety.min_clearance_m, cfg.safety.drone_radius_m, cfg.safety.min_height_m) == (0.25, 0.3, 0.05)
    with pytest.raises(ConfigError, match=r"fly.yaml: safety.min_clearence_m: unknown key"):
        load_fly_config(write(tmp_path, "safety:\n  min_clearence_m: 0.5\n"))


def test_the_template_is_refused_as_shipped_naming_the_first_placeholder(mission):
    cfg = load_fly_config(TEMPLATE)  # a valid file (tests/unit/test_config.py loads it too) ...
    err = refusal(cfg, TEMPLATE, mission)  # ... that cannot fly
    assert err.key == "camera.calibration_file" and "placeholder" in str(err) and "must_set" in str(err)
    assert {"camera.tilt_deg", "camera.position_body_m", "safety.drone_radius_m", "safety.geofence_box_ned_m",
            "abort.low_battery_pct"} <= set(cfg.must_set)


def test_the_templates_placeholder_calibration_file_is_refused_once_must_set_is_empty(mission):
    cfg = dataclasses.replace(load_fly_config(TEMPLATE), must_set=())
    err = refusal(cfg, TEMPLATE, mission)
    assert err.key == "camera.calibration_file" and "file not found: CHANGE-ME/" in str(err)


def test_the_template_flies_once_its_keys_are_set(tmp_path, mission):
    calib = write(tmp_path, OPENCV_CALIBRATION, "calib.yaml")
    text = TEMPLATE.read_text().replace("CHANGE-ME/camera_calibration.yaml", str(calib))
    text = text[:text.index("\nmust_set:")] + "\n"
    path = write(tmp_path, text)
    cfg = load_fly_config(path)
    check_flyable(cfg, str(path), *mission)
    assert cfg.safety.geofence_box_ned_m == (-10.0, 10.0, -10.0, 10.0)
    assert mission_config_for(cfg, mission[1]).abort.low_battery_pct == 30.0  # the drone's battery threshold
    assert mission_config_for(FlyConfig(), mission[1]) == mission[1]  # none given: the mission file's


def test_a_calibration_file_that_does_not_parse_is_refused(tmp_path, mission):
    bad = write(tmp_path, "image_width: 640\nimage_height: 480\n", "calib.yaml")
    path = write(tmp_path, f"camera:\n  calibration_file: {bad}\n")
    err = refusal(load_fly_config(path), path, mission)
    assert err.key == "camera.calibration_file" and "camera_matrix" in str(err)


def test_must_set_names_only_keys_of_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"fly.yaml: must_set\[1\]: unknown key 'camera.tilt'"):
        load_fly_config(write(tmp_path, "must_set: [camera.tilt_deg, camera.tilt]\n"))


def test_margins_the_mission_cannot_meet_are_refused(tmp_path, mission):
    plan, mcfg = mission
    reach, part, floor = closest_planned_approach(plan, mcfg, FlyConfig().camera)
    assert (part, floor) == ("mirror_l", 0.45) and reach == pytest.approx(0.57)  # the mirrors' floor + 0.12 m lead
    # the schema's SafetyConfig() defaults: the drone's centre 1 m off the hull, no headlight or mirror reached
    path = write(tmp_path, "safety:\n  min_clearance_m: 1.0\n  drone_radius_m: 0.0\n")
    err = refusal(load_fly_config(path), path, mission)
    assert err.key == "safety.min_clearance_m" and "cannot be met" in str(err) and "0.57 m" in str(err)
    # a bigger drone with the CNN's clearance: refused; at the deepest floor's reach exactly: flies
    assert refusal(load_fly_config(write(tmp_path, "safety:\n  drone_radius_m: 0.4\n")), path, mission)
    check_flyable(load_fly_config(write(tmp_path, "safety:\n  drone_radius_m: 0.32\n")), "f", *mission)
    # a mission with a part without a depth floor plans no closest approach: nothing to refuse
    no_floor = dataclasses.replace(mcfg, part_ibvs=dataclasses.replace(mcfg.part_ibvs, min_depth_m=0.0))
    assert closest_planned_approach(plan, no_floor, FlyConfig().camera) is None


def test_a_take_off_altitude_outside_the_altitude_band_is_refused(tmp_path, mission):
    path = write(tmp_path, "safety:\n  max_height_m: 2.0\n")
    err = refusal(load_fly_config(path), path, mission)
    assert err.key == "safety.max_height_m" and "take-off altitude 2.5 m" in str(err)


def test_mavinspect_fly_refuses_the_template_in_one_line_before_connecting(capsys):
    from app.cli.cli import main

    assert main(["fly", "--video", "rtsp://127.0.0.1:1/none", "--config", str(TEMPLATE)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mavinspect: error: {TEMPLATE}: camera.calibration_file: still a placeholder"), err
    assert "\n" not in err
