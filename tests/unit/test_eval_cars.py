"""app/evaluation/eval_cars.py, the cars of ``mavinspect eval`` (issue 13, instance invariance): the random cars
of ``--random-cars`` are deterministic in the seed, balanced over the styles, drawn over each style's
whole range, never a car the shipped networks were trained on nor an evaluation car, and written as
YAML that loads back to the same spec; ``--cars`` resolves names and YAML paths. The flight and the
command line: tests/integration/test_eval_random_cars.py."""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml

import app.evaluation.eval_cars as eval_cars
from app.evaluation.eval_cars import STREAM_EVAL_CARS, random_cars, random_styles, resolve_car, write_random_cars
from sitl.cars.car import ALL_STYLES, STYLES, TEMPLATE_CAR, evaluation_car_names, load_car, shipped_car_names

ROOT = Path(__file__).resolve().parents[2]


# --- the draw ---------------------------------------------------------------------------------


def test_the_same_seed_draws_the_same_cars_and_car_i_does_not_depend_on_n():
    a, b = random_cars(8, 1000), random_cars(8, 1000)
    assert a == b
    assert random_cars(3, 1000) == a[:3] and random_cars(12, 1000)[:8] == a
    other = random_cars(8, 1001)
    assert not {s for _, s in a} & {s for _, s in other}
    assert all(re.fullmatch(rf"random-1000-{i:02d}-({'|'.join(ALL_STYLES)})", n) for i, (n, _) in enumerate(a))
    assert all(n.endswith(s.style) for n, s in a)


@pytest.mark.parametrize("seed", [0, 7, 1000, 123456])
@pytest.mark.parametrize("n", [7, 9, 15])
def test_styles_are_balanced(seed, n):
    counts = Counter(s.style for _, s in random_cars(n, seed))
    assert set(counts) == set(ALL_STYLES) > set(STYLES)  # n >= 7: every style, the sports and city cars too
    assert max(counts.values()) - min(counts.values()) <= 1
    assert Counter(random_styles(n, seed)) == counts


def test_the_draw_covers_each_styles_whole_range():
    """Car i draws sitl.cars.car.random_car uniformly over its style's EXTENDED_RANGES: over many seeds the
    heights and lengths reach both ends of each style's range (a 1.1 m sports car, a 2.5 m city car,
    a 2.8 m tall van, a 2.8 m bed)."""
    from sitl.cars.car_random import EXTENDED_RANGES

    specs = [s for seed in range(80) for _, s in random_cars(14, seed)]
    for style, ranges in EXTENDED_RANGES.items():
        mine = [s for s in specs if s.style == style]
        for key, field in (("height", "height_m"), ("length", "length_m"), ("belt", "belt_height_m")):
            lo, hi = ranges[key]
            values = [getattr(s, field) for s in mine]
            assert min(values) < lo + 0.1 * (hi - lo) and max(values) > hi - 0.1 * (hi - lo), (style, key)


def _training_sets() -> list[tuple[int, int]]:
    """(seed, count) of every random-car `dataset synth` set the shipped networks' card names."""
    card = (ROOT / "weights" / "lite" / "MODEL_CARD.md").read_text()
    sets = set()
    for cmd in re.findall(r"dataset synth ([^`]*)`", card):
        if "--cars" in cmd or "--sequences" in cmd:  # the 12 evaluation cars: held-out sets
            continue
        sets.add((int(re.search(r"--seed (\d+)", cmd).group(1)), int(re.search(r"--count (\d+)", cmd).group(1))))
    return sorted(sets)


def test_random_cars_are_never_a_training_car_whatever_the_seed():
    from sitl.datagen import dataset, dataset_sequences

    dataset_streams = {dataset.STREAM_PLAN, dataset.STREAM_CAR, dataset.STREAM_VIEW,
                       dataset_sequences.STREAM_SEQUENCE, dataset_sequences.STREAM_PATH}
    assert STREAM_EVAL_CARS not in dataset_streams  # disjoint rng streams for every seed
    sets = _training_sets()
    assert {s for s, _ in sets} >= {0, 3, 5, 6, 40, 45}, sets
    pool = dataset.CarPool()  # the training sets' cars, drawn as `dataset synth` draws them
    trained = {pool.choose(b, np.random.default_rng([seed, dataset.STREAM_CAR, b])).spec
               for seed, count in sets for b in range(math.ceil(count / dataset.VIEWS_PER_CAR))}
    assert len(trained) > 1500
    for seed in sorted({s for s, _ in sets} | {1000}):  # the training seeds themselves too
        assert not {s for _, s in random_cars(20, seed)} & trained, seed


def test_random_cars_are_never_an_evaluation_car(monkeypatch):
    shipped = {load_car(n) for n in evaluation_car_names() + [TEMPLATE_CAR]}
    for seed in (0, 1000):
        for name, spec in random_cars(10, seed):
            assert spec not in shipped and name not in shipped_car_names()
    # a draw that happened to be an evaluation car is drawn again, from its own stream
    real, calls = eval_cars.random_car, []

    def first_suv_a(rng, style, extended):
        calls.append(rng)
        return load_car("suv_a") if len(calls) == 1 else real(rng, style, extended)

    monkeypatch.setattr(eval_cars, "random_car", first_suv_a)
    spec = eval_cars.draw_random_car(5, 0, "suv")
    assert len(calls) == 2 and spec != load_car("suv_a") and spec.style == "suv"
    assert spec == real(np.random.default_rng([5, STREAM_EVAL_CARS, 0, 1]), "suv", extended=True)


def test_bad_counts_and_seeds_are_refused():
    for n in (0, -1, 1000, True):
        with pytest.raises(ValueError, match="--random-cars"):
            random_cars(n, 0)
    with pytest.raises(ValueError, match="--seed"):
        random_cars(3, -1)


# --- the YAML files ---------------------------------------------------------------------------


def test_random_cars_are_written_as_yaml_that_loads_back(tmp_path):
    cars = write_random_cars(tmp_path / "cars", 3, [1000, 5])
    assert [c.name for c in cars] == [n for s in (1000, 5) for n, _ in random_cars(3, s)]
    for c in cars:
        path = Path(c.file)
        assert path == (tmp_path / "cars" / f"{c.name}.yaml").resolve() and path.is_file()
        assert load_car(path) == c.spec  # bit for bit: the flown car is the drawn one
        text = path.read_text()
        assert text.startswith("# Random evaluation car") and f"--cars {path} --seed {c.seed}" in text
        assert yaml.safe_load(text)["style"] == c.spec.style
        d = c.describe()
        assert d["rng_entropy"] == [c.seed, STREAM_EVAL_CARS, c.drawn[1]] and d["file"] == str(path)


def test_cars_takes_yaml_paths_and_names(tmp_path, monkeypatch):
    shipped = resolve_car(str(ROOT / "config" / "cars" / "suv_a.yaml"))
    assert (shipped.name, shipped.ref) == ("suv_a", "suv_a")  # flies exactly as --cars suv_a
    own = tmp_path / "tall_city.yaml"
    own.write_text((ROOT / "config" / "cars" / "compact.yaml").read_text())
    monkeypatch.chdir(tmp_path)
    car = resolve_car("tall_city.yaml")
    assert car.name == "tall_city" and car.ref == str(own.resolve()) and car.spec == load_car("compact")
