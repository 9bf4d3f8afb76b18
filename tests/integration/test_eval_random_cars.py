"""``mavinspect eval --random-cars N`` and ``--cars PATH.yaml`` end to end in one process: a random
car is flown in lockstep and scored like the shipped ones, re-flown from its YAML it starts where it
did (from any folder), and a bad car file is one error naming the file and the key (nothing written). The draw itself:
tests/unit/test_eval_cars.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from app.cli.cli import main
from app.evaluation.eval import format_table, run_eval
from app.evaluation.eval_cars import random_cars
from sitl.cars.car import load_car

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
TINY = {"width_px": 160, "height_px": 120, "fx_px": 80.0, "fy_px": 80.0, "cx_px": 80.0, "cy_px": 60.0,
        "rate_hz": 10.0}  # as tests/integration/test_lockstep.py: the default field of view, fast


# --- the command line ---------------------------------------------------------------------------


@pytest.mark.parametrize("text, words", [
    ("style: sedan\nlenght_m: 4.5\n", ["lenght_m", "unknown key"]),
    ("style: sedan\nheight_m: 9\n", ["height_m", "must be <="]),
    ("style: sedan\nlength_m: [oops\n", ["malformed YAML"]),
    (None, ["file not found"]),
])
def test_a_bad_cars_file_is_one_error_naming_file_and_key(tmp_path, capsys, text, words):
    car = tmp_path / "bad.yaml"
    if text is not None:
        car.write_text(text)
    out = tmp_path / "eval"
    assert main(["eval", "--out", str(out), "--cars", str(car), "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavinspect: error: --cars: ") and "Traceback" not in err
    for w in [str(car), *words]:
        assert w in err, err
    assert not out.exists()  # nothing flown, nothing written


def test_unknown_names_and_clashing_names_are_refused(tmp_path, capsys):
    assert main(["eval", "--out", str(tmp_path / "a"), "--cars", "tractor"]) == 2
    assert "unknown car" in capsys.readouterr().err
    twin = tmp_path / "suv_a.yaml"
    twin.write_text((ROOT / "config" / "cars" / "van_a.yaml").read_text())
    assert main(["eval", "--out", str(tmp_path / "b"), "--cars", "suv_a", str(twin)]) == 2
    assert "share the name 'suv_a'" in capsys.readouterr().err
    assert main(["eval", "--out", str(tmp_path / "c"), "--random-cars", "0"]) == 2
    assert "--random-cars" in capsys.readouterr().err
    assert main(["eval", "--out", str(tmp_path / "d"), "--random-cars", "2", "--seed", "-3"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "abcd")


# --- one real flight --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("random_eval")
    summary = run_eval(out, random_cars=1, seeds=[1000], jobs=1, sides=("front",), camera=TINY,
                       max_time_s=120.0, echo=lambda s: None)
    return out, summary


def test_a_random_car_is_flown_and_scored_like_the_shipped_ones(random_eval):
    out, summary = random_eval
    name = "random-1000-00-suv"
    path = (out / "cars" / f"{name}.yaml").resolve()
    assert load_car(path) == random_cars(1, 1000)[0][1]
    (run,) = summary["runs"]
    assert run["car"] == name and run["car_file"] == str(path) and run["style"] == "suv"
    assert run["run_dir"] == str(out / f"{name}-s1000")
    meta = json.loads((out / f"{name}-s1000" / "run.json").read_text())
    assert meta["car"] == str(path) and meta["seed"] == 1000 and meta["complete"]
    assert [p["name"] for p in run["parts"]] == ["headlight_l", "headlight_r"]
    assert run["outcome"] == "completed" and run["collisions"] == 0
    assert summary["cars"] == [name] and summary["car_files"] == {name: str(path)}
    (drawn,) = summary["random_cars"]["cars"]
    assert drawn["name"] == name and drawn["style"] == "suv" and drawn["seed"] == 1000 and drawn["index"] == 0
    assert json.loads((out / "summary.json").read_text())["random_cars"] == summary["random_cars"]
    table = format_table(summary)
    assert f"{name} headlight_l" in table and f"{name} -> completed" in table


def test_a_random_car_re_flown_from_its_yaml_starts_where_it_did(random_eval, tmp_path):
    out, summary = random_eval
    path = out / "cars" / "random-1000-00-suv.yaml"
    again = run_eval(tmp_path / "again", cars=[str(path)], seeds=[1000], jobs=1, sides=("front",), camera=TINY,
                     max_time_s=2.0, echo=lambda s: None)
    assert again["runs"][0]["car"] == "random-1000-00-suv" and again["random_cars"] is None

    def start(run_dir):
        return yaml.safe_load((Path(run_dir) / "config.yaml").read_text())["runner"]["start_ned"]

    assert start(again["runs"][0]["run_dir"]) == start(summary["runs"][0]["run_dir"])


def test_a_yaml_car_starts_where_it_did_from_another_folder(random_eval, tmp_path):
    """The run's seed hashes the car's name, not where its file is: `--random-cars N --seed S --out DIR`
    flies the same flights into any DIR."""
    import shutil

    from app.drivers.lockstep import run_seed

    out, summary = random_eval
    moved = tmp_path / "elsewhere" / "random-1000-00-suv.yaml"
    moved.parent.mkdir()
    shutil.copy(out / "cars" / "random-1000-00-suv.yaml", moved)
    assert run_seed(str(moved), 1000) == run_seed(str(out / "cars" / "random-1000-00-suv.yaml"), 1000)
    assert run_seed(str(moved), 1000) != run_seed(str(moved), 1001)
    again = run_eval(tmp_path / "again", cars=[str(moved)], seeds=[1000], jobs=1, sides=("front",), camera=TINY,
                     max_time_s=2.0, echo=lambda s: None)

    def start(run_dir):
        return yaml.safe_load((Path(run_dir) / "config.yaml").read_text())["runner"]["start_ned"]

    assert start(again["runs"][0]["run_dir"]) == start(summary["runs"][0]["run_dir"])
