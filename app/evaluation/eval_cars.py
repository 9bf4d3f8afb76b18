"""The cars of ``mavinspect eval``: shipped names, car YAML files, and random procedural cars.

``--cars`` takes shipped names (``config/cars/NAME.yaml``) and car YAML paths (the same format);
a YAML car goes by its file's stem in the table and the run folder names.

``--random-cars N`` draws, for each ``--seed S``, N procedural cars that no shipped network was
trained on and that are none of the 12 evaluation cars:

- car ``i`` (0..N-1) is ``sitl.cars.car.random_car(np.random.default_rng([S, STREAM_EVAL_CARS, i]), style,
  extended=True)``: the generator's evaluation ranges (``sitl.cars.car_random.EXTENDED_RANGES``: each
  training style widened to its kind's extremes, plus a low sports car and a tiny city car), drawn
  uniformly;
- its style is the ``i``-th of a sequence of seeded permutations of ``sitl.cars.car.ALL_STYLES`` (rng
  ``default_rng([S, STREAM_EVAL_CARS])``): every 7 consecutive cars are one of each style, and a
  shorter run draws its styles evenly;
- ``mavinspect dataset synth`` (every set the shipped weights were trained on) draws its cars from
  ``default_rng([seed, 1, block])`` and ``[seed, 3, k]`` (sitl/datagen/dataset.py, sitl/datagen/dataset_sequences.py:
  streams 0-4), so the eval's stream word ``STREAM_EVAL_CARS`` keeps the two disjoint for EVERY
  seed, the training seeds (0, 3, 5, 6, 40, 45) included;
- a draw equal to an evaluation car or the template would be drawn again (``[S, STREAM_EVAL_CARS,
  i, attempt]``), which a continuous draw never needs in practice;
- its name is ``random-S-ii-style`` (e.g. ``random-1000-03-suv``); the same (S, i) is the same car
  whatever N, so ``--random-cars 20`` starts with the cars of ``--random-cars 8``.

Each random car is written to ``OUT/cars/NAME.yaml`` (full precision: it loads back to the same
spec) and flown from that file, with seed S.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.cars.car import (ALL_STYLES, CARS_DIR, TEMPLATE_CAR, CarSpec, car_yaml, evaluation_car_names, load_car,
                           is_car_path, random_car)

# The random-car stream's second entropy word: sitl.datagen.dataset uses 0-2 (plan, car, view), the image
# sequences 3-4 (sequence, path); tests/test_eval_random_cars.py checks the disjointness.
STREAM_EVAL_CARS = 100
MAX_RANDOM_CARS = 999
MAX_REDRAWS = 10
RANDOM_PREFIX = "random-"


@dataclass(frozen=True)
class EvalCar:
    """One car of an evaluation.

    ``name`` names it in the table and the run folders; ``ref`` is what app.drivers.lockstep.run_lockstep
    gets (a shipped name, or the absolute path of a YAML file: its run seed hashes that text);
    ``seed`` is the one seed a random car is flown with (None: every ``--seed``); ``drawn``
    (seed, index) of a random car."""

    name: str
    ref: str
    spec: CarSpec
    seed: int | None = None
    drawn: tuple[int, int] | None = None

    @property
    def file(self) -> str | None:
        return self.ref if self.ref.endswith((".yaml", ".yml")) else None

    def describe(self) -> dict:
        d = {"name": self.name, "style": self.spec.style, "file": self.file, **proportions(self.spec)}
        if self.drawn is not None:
            d.update(seed=self.drawn[0], index=self.drawn[1],
                     rng_entropy=[self.drawn[0], STREAM_EVAL_CARS, self.drawn[1]])
        return d


def proportions(spec: CarSpec) -> dict:
    """The main proportions (metres) a failure is read against."""
    keys = ("length_m", "width_m", "height_m", "belt_height_m", "ground_clearance_m", "hood_length_m",
            "trunk_length_m", "windshield_run_m", "wheel_radius_m", "headlight_z_m", "headlight_width_m",
            "headlight_height_m", "mirror_width_m", "mirror_height_m")
    out = {k: round(float(getattr(spec, k)), 3) for k in keys}
    out["roof_length_m"] = round(spec.roof_length_m, 3)
    out["mirror_is_body_coloured"] = spec.mirror_rgb == spec.body_rgb
    return out


# --- --cars ---------------------------------------------------------------------------------


def resolve_car(entry: str) -> EvalCar:
    """A shipped name or a car YAML path; a bad one is a ValueError naming the file and key
    (sitl.cars.car.load_car's ConfigError). A YAML file that is a shipped car goes by its name."""
    entry = str(entry)
    try:
        spec = load_car(entry)
    except ValueError as exc:
        raise ValueError(f"--cars: {exc}") from None
    if not is_car_path(entry):
        return EvalCar(entry, entry, spec)
    path = Path(entry)
    if not path.exists():  # load_car found a shipped file by its bare file name
        path = CARS_DIR / path.name
    path = path.resolve()
    if path.parent == CARS_DIR.resolve():
        return EvalCar(path.stem, path.stem, spec)
    return EvalCar(path.stem, str(path), spec)


def resolve_cars(entries: list[str] | None, default_all: bool = True) -> list[EvalCar]:
    """``--cars``: every entry resolved; none given means the 12 evaluation cars (``default_all``)."""
    if not entries:
        return [resolve_car(n) for n in evaluation_car_names()] if default_all else []
    return [resolve_car(e) for e in entries]


# --- --random-cars --------------------------------------------------------------------------


def random_styles(n: int, seed: int) -> list[str]:
    """The styles of random cars 0..n-1 of ``seed``: consecutive seeded permutations of ALL_STYLES."""
    rng = np.random.default_rng([seed, STREAM_EVAL_CARS])
    styles: list[str] = []
    while len(styles) < n:
        styles.extend(ALL_STYLES[int(k)] for k in rng.permutation(len(ALL_STYLES)))
    return styles[:n]


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"--seed: with --random-cars a seed must be a non-negative integer, got {seed!r}")
    return int(seed)


@functools.lru_cache(maxsize=1)
def _shipped_specs() -> tuple[CarSpec, ...]:
    return tuple(load_car(n) for n in evaluation_car_names() + [TEMPLATE_CAR])


def draw_random_car(seed: int, index: int, style: str) -> CarSpec:
    """Random car ``index`` of ``seed`` (module docstring): never an evaluation car or the template."""
    taken = _shipped_specs()
    for attempt in range(MAX_REDRAWS):
        entropy = [seed, STREAM_EVAL_CARS, index] + ([attempt] if attempt else [])
        spec = random_car(np.random.default_rng(entropy), style, extended=True)
        if spec not in taken:
            return spec
    raise RuntimeError(f"random car {index} of seed {seed} drew a shipped car {MAX_REDRAWS} times")


def random_car_name(seed: int, index: int, style: str) -> str:
    return f"{RANDOM_PREFIX}{seed}-{index:02d}-{style}"


def random_cars(n: int, seed: int) -> list[tuple[str, CarSpec]]:
    """(name, spec) of random cars 0..n-1 of ``seed``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_RANDOM_CARS:
        raise ValueError(f"--random-cars: must be an integer in 1..{MAX_RANDOM_CARS}, got {n!r}")
    seed = _check_seed(seed)
    return [(random_car_name(seed, i, style), draw_random_car(seed, i, style))
            for i, style in enumerate(random_styles(int(n), seed))]


def write_random_cars(cars_dir: Path, n: int, seeds) -> list[EvalCar]:
    """Draw ``n`` random cars per seed, write each to ``cars_dir/NAME.yaml`` and return them, each
    referring to its file (absolute) and flown with its own seed."""
    drawn = [(int(s), i, name, spec) for s in seeds for i, (name, spec) in enumerate(random_cars(n, s))]
    cars_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for seed, i, name, spec in drawn:
        path = (cars_dir / f"{name}.yaml").resolve()
        header = (f"Random evaluation car {name!r}: a {spec.style}, car {i} of `mavinspect eval --random-cars "
                  f"--seed {seed}`\n(sitl.cars.car.random_car on numpy default_rng([{seed}, {STREAM_EVAL_CARS}, {i}]), "
                  f"app/evaluation/eval_cars.py). Keys: sitl/cars/car.py CarSpec.\nRe-fly: mavinspect eval --cars {path} "
                  f"--seed {seed} --out DIR")
        path.write_text(car_yaml(spec, header))
        out.append(EvalCar(name, str(path), spec, seed=seed, drawn=(seed, i)))
    return out


def check_names(names: list[str]) -> None:
    """Two cars of one evaluation may not share a name (their run folders would)."""
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--cars: two cars share the name {dup[0]!r} (a YAML file goes by its stem); "
                         "rename one")
