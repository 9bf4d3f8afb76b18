"""The cars of a synthetic set (``mavinspect dataset synth --cars/--exclude``): one per car block.

By default each block gets a new car from ``sitl.cars.car_random.random_car`` (the training ranges) and
every ``TEMPLATE_EVERY``-th block the template car; the 12 named evaluation cars are used only
when ``cars`` names them. The independent views (``sitl.datagen.dataset``) and the image sequences
(``sitl.datagen.dataset_sequences``) draw their cars from the same :class:`CarPool`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.cars.car import TEMPLATE_CAR, CarSpec, evaluation_car_names, load_car, random_car, shipped_car_names

TEMPLATE_EVERY = 10  # by default, every 10th car block is the template car (``--exclude template``)


@dataclass(frozen=True)
class CarChoice:
    """One car block's car: its name (``random_NNNNN`` for generated ones) and its spec."""

    name: str
    spec: CarSpec
    file: str  # where the spec is written, relative to the dataset folder


class CarPool:
    """The cars of a set: the given ones (cycled block by block), or random cars.

    By default each block gets a new car from ``random_car`` (the generator's
    whole distribution) and every ``TEMPLATE_EVERY``-th block the template car;
    the named evaluation cars are only used when ``cars`` names them.
    """

    def __init__(self, cars: list[str] | None = None, exclude: tuple[str, ...] | list[str] = ()):
        excluded = {_car_key(c) for c in exclude}
        for c in exclude:  # an unknown name in --exclude is as wrong as in --cars
            load_car(c)
        self.given: list[tuple[str, CarSpec]] | None = None
        if cars:
            keep = [c for c in dict.fromkeys(cars) if _car_key(c) not in excluded]
            if not keep:
                raise ValueError(f"--exclude {' '.join(exclude)} leaves none of --cars {' '.join(cars)}")
            self.given = [(_car_key(c), load_car(c)) for c in keep]
            names = [n for n, _ in self.given]
            if len(set(names)) < len(names):
                raise ValueError(f"--cars: two cars share a name ({', '.join(names)}); rename a YAML file")
        self.use_template = TEMPLATE_CAR not in excluded and TEMPLATE_CAR in shipped_car_names()
        self.template = load_car(TEMPLATE_CAR) if self.use_template else None

    def describe(self) -> dict:
        if self.given is not None:
            return {"mode": "given", "names": [n for n, _ in self.given]}
        return {"mode": "random", "template_every": TEMPLATE_EVERY if self.use_template else None,
                "never_used": evaluation_car_names()}

    def choose(self, block: int, rng: np.random.Generator) -> CarChoice:
        if self.given is not None:
            name, spec = self.given[block % len(self.given)]
            return CarChoice(name, spec, f"cars/{name}.yaml")
        if self.use_template and block % TEMPLATE_EVERY == TEMPLATE_EVERY - 1:
            return CarChoice(TEMPLATE_CAR, self.template, f"cars/{TEMPLATE_CAR}.yaml")
        name = f"random_{block:05d}"
        return CarChoice(name, random_car(rng), f"cars/{name}.yaml")


def _car_key(name_or_path: str) -> str:
    """The name a car goes by in the set: a shipped name, or a YAML file's stem."""
    return Path(str(name_or_path)).stem
