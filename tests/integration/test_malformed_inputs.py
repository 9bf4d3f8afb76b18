"""Malformed input files and command-line values, fuzzed with hypothesis (issue 15, the real-time matrix's
last part): a sim config, a fly config, a car spec, a mission and a camera calibration, each a shipped
valid file with one thing broken (a value of the wrong type or out of range, a key removed or unknown,
a list where a mapping belongs, text that is no YAML at all), and the commands' vector options.

Every one must end as one clear line (``mavinspect: error: ...`` naming the file, or the option and its
value) and exit code 2, never a traceback, never a take-off: the commands run in this process up to the
point where a flight would start (the simulator child's start, the MAVLink link), which raises
``WouldFly``; an input that still is valid after its change reaches it, and that is fine too.
"""

from __future__ import annotations

import copy
import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli.cli import main
from config import config_path

SETTINGS = settings(max_examples=15, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
COUNTER = itertools.count()
pytestmark = pytest.mark.slow  # about 20 s: 105 commands run in this process


class WouldFly(BaseException):
    """The command accepted its inputs and was about to start a flight."""


@pytest.fixture
def no_flight(monkeypatch):
    import app.links.link_mavsdk
    import app.cli.mission_cmd

    def refuse(*args, **kwargs):
        raise WouldFly

    monkeypatch.setattr(app.cli.mission_cmd.SimChild, "start", refuse)
    monkeypatch.setattr(app.links.link_mavsdk, "MavsdkLink", refuse)


# --- one thing broken in a valid document ----------------------------------------------------

VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10 ** 12, 10 ** 12),
                   st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                   st.lists(st.integers(-5, 5), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
GARBAGE = st.sampled_from(["{", "a: [1, 2", "\t- x\n  y: :", "key: value\n  - bad indent", "\x00\x01\x02",
                           "--- [1, 2, 3]", "just a string", "- a\n- b", "a: &x 1\nb: *y", "3.14"])


def _leaves(doc, path=()):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(doc, list) and doc and all(isinstance(x, dict) for x in doc):
        for i, v in enumerate(doc):
            yield from _leaves(v, path + (i,))
    if path:
        yield path


def _set(doc, path, value):
    for k in path[:-1]:
        doc = doc[k]
    doc[path[-1]] = value


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _delete(doc, path):
    for k in path[:-1]:
        doc = doc[k]
    if isinstance(doc, dict):
        del doc[path[-1]]


@st.composite
def broken_text(draw, base: dict) -> str:
    """The YAML text of ``base`` with one thing broken."""
    op = draw(st.sampled_from(["replace", "replace", "delete", "unknown", "garbage"]))
    if op == "garbage":
        return draw(GARBAGE)
    doc = copy.deepcopy(base)
    paths = sorted(_leaves(doc), key=str)
    path = draw(st.sampled_from(paths))
    if op == "replace":
        _set(doc, path, draw(VALUES))
    elif op == "delete":
        _delete(doc, path)
    else:  # an unknown key in the nearest mapping that holds the drawn leaf (not in a list)
        parent = path[:-1]
        while parent and not isinstance(_get(doc, parent), dict):
            parent = parent[:-1]
        _set(doc, parent + (draw(st.sampled_from(["tilt", "speed_ms", "Width_px", "extra"])),), 1.0)
    return yaml.safe_dump(doc, allow_unicode=True)


def _run(tmp_path: Path, capsys, argv: list[str], named: str) -> None:
    """``argv`` ends in one error line naming ``named`` with code 2, or reaches the flight (WouldFly)."""
    out = tmp_path / f"run{next(COUNTER)}"
    try:
        code = main(argv + ["--out", str(out)])
    except WouldFly:
        capsys.readouterr()
        return
    except SystemExit as exc:  # argparse's own refusals: usage, then one error line
        code = exc.code
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert code == 2, (code, err)
    assert "Traceback" not in err and lines, err
    assert lines[-1].startswith("mavinspect") and "error" in lines[-1] and named in lines[-1], err
    assert len([line for line in lines if not line.startswith("usage:") and not line.startswith(" ")]) == 1, err


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{next(COUNTER)}_{name}"
    path.write_text(text)
    return path


SIM_BASE = yaml.safe_load(config_path("sim.yaml").read_text())
FLY_BASE = yaml.safe_load(config_path("fly/px4_sitl.yaml").read_text())
CAR_BASE = yaml.safe_load(config_path("cars/suv_a.yaml").read_text())
MISSION_BASE = yaml.safe_load(config_path("missions/car_inspection.yaml").read_text())
MISSION_BASE["category_file"] = str(config_path("missions") / MISSION_BASE["category_file"])
MISSION_BASE["template_file"] = str(config_path("missions") / MISSION_BASE["template_file"])


@SETTINGS
@given(data=st.data())
def test_a_broken_sim_config_is_one_line_naming_it(tmp_path, capsys, no_flight, data):
    path = _write(tmp_path, "sim.yaml", data.draw(broken_text(SIM_BASE)))
    _run(tmp_path, capsys, ["sim", "--car", "suv_a", "--config", str(path)], path.name)


@SETTINGS
@given(data=st.data())
def test_a_broken_car_spec_is_one_line_naming_it(tmp_path, capsys, no_flight, data):
    path = _write(tmp_path, "car.yaml", data.draw(broken_text(CAR_BASE)))
    _run(tmp_path, capsys, ["sim", "--car", str(path)], path.name)


@SETTINGS
@given(data=st.data())
def test_a_broken_mission_is_one_line_naming_it(tmp_path, capsys, no_flight, data):
    path = _write(tmp_path, "mission.yaml", data.draw(broken_text(MISSION_BASE)))
    _run(tmp_path, capsys, ["sim", "--car", "suv_a", "--mission", str(path)], path.name)


@SETTINGS
@given(data=st.data())
def test_a_broken_fly_config_is_one_line_naming_it(tmp_path, capsys, no_flight, data):
    path = _write(tmp_path, "fly.yaml", data.draw(broken_text(FLY_BASE)))
    _run(tmp_path, capsys, ["fly", "--video", "http://127.0.0.1:9/video", "--mjpeg", "--perception", "cnn",
                            "--config", str(path)], path.name)


def _calibration_text(tmp_path: Path) -> str:
    path = tmp_path / "calib_base.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[320.0, 0, 320], [0, 320, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    return path.read_text()


@SETTINGS
@given(cut=st.integers(0, 400), junk=st.sampled_from(["", "x", "]]", "\x00", "- 1", "nan", "1e999", ": :"]))
def test_a_broken_calibration_file_is_one_line_naming_the_key(tmp_path, capsys, no_flight, cut, junk):
    text = _calibration_text(tmp_path)
    calib = _write(tmp_path, "calib.yaml", text[:len(text) - cut] + junk)
    fly = dict(FLY_BASE, camera={**FLY_BASE.get("camera", {}), "calibration_file": str(calib)})
    path = _write(tmp_path, "fly.yaml", yaml.safe_dump(fly))
    _run(tmp_path, capsys, ["fly", "--video", "http://127.0.0.1:9/video", "--mjpeg", "--perception", "cnn",
                            "--config", str(path)], "calibration_file")


@SETTINGS
@given(value=st.one_of(st.text(max_size=16), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4)
                       .map(lambda xs: ",".join(str(x) for x in xs))))
def test_a_bad_start_value_is_one_line_naming_the_option(tmp_path, capsys, no_flight, value):
    _run(tmp_path, capsys, ["sim", "--car", "suv_a", f"--start={value}"], "--start")


@SETTINGS
@given(value=st.one_of(st.text(max_size=8), st.floats(allow_nan=True, allow_infinity=True).map(str)))
def test_a_bad_seed_or_oracle_value_is_one_line_naming_the_option(tmp_path, capsys, no_flight, value):
    _run(tmp_path, capsys, ["sim", "--car", "suv_a", f"--seed={value}"], "--seed")
