"""Random procedural cars: per-style ranges of the main proportions, drawn uniformly.

Two sets of ranges: :data:`TRAINING_RANGES` (ordinary cars of five styles, what ``dataset synth``
draws, so the shipped networks' training sets are reproducible) and :data:`EXTENDED_RANGES` (the
evaluation's: each style widened to its kind's extremes, plus a low sports car and a tiny city car),
which ``mavinspect eval --random-cars`` draws (app/evaluation/eval_cars.py) to test the mission on shapes no one
tuned it on.
"""

from __future__ import annotations

import numpy as np

from sitl.cars.car import STYLES, CarSpec, RGB

# Per style: uniform ranges (lo, hi) of the main proportions, metres: those of ordinary cars, which
# `dataset synth` draws (so the shipped networks' training sets stay reproducible: never change them).
TRAINING_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "sedan": dict(length=(4.2, 5.0), width=(1.72, 1.9), height=(1.38, 1.52), belt=(0.84, 0.98),
                  clearance=(0.12, 0.18), hood=(0.95, 1.25), trunk=(0.75, 1.05), ws=(0.6, 0.9),
                  rear=(0.45, 0.75), radius=(0.3, 0.34), cabin_inset=(0.12, 0.3), roof=(0.8, 1.2),
                  front_oh=(0.4, 0.6), rear_oh=(0.45, 0.75)),
    "hatchback": dict(length=(3.6, 4.3), width=(1.65, 1.8), height=(1.42, 1.56), belt=(0.84, 0.96),
                      clearance=(0.12, 0.17), hood=(0.8, 1.0), trunk=(0.0, 0.12), ws=(0.55, 0.8),
                      rear=(0.2, 0.4), radius=(0.28, 0.32), cabin_inset=(0.1, 0.25), roof=(0.9, 1.3),
                      front_oh=(0.35, 0.5), rear_oh=(0.3, 0.45)),
    "suv": dict(length=(4.4, 4.95), width=(1.82, 1.98), height=(1.66, 1.86), belt=(1.05, 1.2),
                clearance=(0.2, 0.26), hood=(0.95, 1.2), trunk=(0.0, 0.1), ws=(0.45, 0.65),
                rear=(0.08, 0.2), radius=(0.35, 0.4), cabin_inset=(0.05, 0.15), roof=(1.2, 1.9),
                front_oh=(0.4, 0.55), rear_oh=(0.4, 0.6)),
    "van": dict(length=(4.8, 5.6), width=(1.9, 2.05), height=(1.95, 2.4), belt=(1.0, 1.15),
                clearance=(0.16, 0.22), hood=(0.45, 0.8), trunk=(0.0, 0.0), ws=(0.35, 0.6),
                rear=(0.0, 0.05), radius=(0.32, 0.36), cabin_inset=(0.04, 0.12), roof=(2.0, 3.5),
                front_oh=(0.35, 0.5), rear_oh=(0.35, 0.6)),
    "pickup": dict(length=(5.0, 5.8), width=(1.85, 2.0), height=(1.75, 1.95), belt=(1.15, 1.3),
                   clearance=(0.22, 0.3), hood=(1.2, 1.5), trunk=(1.6, 2.1), ws=(0.45, 0.65),
                   rear=(0.03, 0.08), radius=(0.36, 0.42), cabin_inset=(0.08, 0.2), roof=(0.6, 1.0),
                   front_oh=(0.45, 0.6), rear_oh=(0.7, 1.0)),
}


def _widened(style: str, **over: tuple[float, float]) -> dict[str, tuple[float, float]]:
    return {**TRAINING_RANGES[style], **over}


# The evaluation's ranges (``mavinspect eval --random-cars``): every training style widened to the
# extremes of its kind, and two kinds the training sets do not have. They reach the shapes the
# mission must meet: a tall front and short hood (city, van), a long bed (pickup to 2.8 m), a low sports
# car (to 1.1 m), a tiny city car (to 2.5 m), a wide tall van (to 2.2 m wide, 2.8 m tall).
EXTENDED_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "sedan": _widened("sedan", length=(4.0, 5.3), width=(1.68, 1.95), height=(1.34, 1.56), hood=(0.85, 1.35)),
    "hatchback": _widened("hatchback", length=(3.4, 4.4), height=(1.4, 1.62), hood=(0.65, 1.05)),
    "suv": _widened("suv", length=(4.2, 5.1), width=(1.78, 2.05), height=(1.6, 1.98), hood=(0.85, 1.25)),
    "van": _widened("van", length=(4.4, 6.2), width=(1.85, 2.2), height=(1.9, 2.8), belt=(0.95, 1.2),
                    hood=(0.3, 0.9)),
    "pickup": _widened("pickup", length=(4.9, 6.3), width=(1.82, 2.1), height=(1.72, 2.05), hood=(1.1, 1.6),
                       trunk=(1.4, 2.8)),
    "sports": dict(length=(4.1, 4.7), width=(1.78, 1.95), height=(1.1, 1.38), belt=(0.7, 0.85),
                   clearance=(0.09, 0.13), hood=(1.1, 1.5), trunk=(0.4, 0.8), ws=(0.8, 1.1),
                   rear=(0.5, 0.9), radius=(0.31, 0.35), cabin_inset=(0.15, 0.3), roof=(0.6, 1.0),
                   front_oh=(0.45, 0.65), rear_oh=(0.4, 0.6)),
    "city": dict(length=(2.5, 3.6), width=(1.5, 1.7), height=(1.45, 1.75), belt=(0.8, 1.0),
                 clearance=(0.12, 0.17), hood=(0.3, 0.7), trunk=(0.0, 0.1), ws=(0.4, 0.7),
                 rear=(0.05, 0.25), radius=(0.26, 0.3), cabin_inset=(0.05, 0.15), roof=(1.0, 1.8),
                 front_oh=(0.25, 0.4), rear_oh=(0.2, 0.35)),
}
ALL_STYLES: tuple[str, ...] = tuple(EXTENDED_RANGES)


def random_car(rng: np.random.Generator, style: str | None = None, extended: bool = False) -> CarSpec:
    """A random valid car; ``style`` None draws one of :data:`STYLES` too.

    Proportions come from per-style ranges (:data:`TRAINING_RANGES`, or with ``extended``
    :data:`EXTENDED_RANGES`, where the styles are :data:`ALL_STYLES`); hood, trunk and window runs
    shrink together when the roof would be shorter than the style's minimum. Mirrors take the body
    colour half the time (the hard case of the paper). The same rng gives the same car.
    """
    ranges = EXTENDED_RANGES if extended else TRAINING_RANGES
    style = str(rng.choice(STYLES)) if style is None else style
    if style not in ranges:
        raise ValueError(f"style must be one of {', '.join(ranges)}, got {style!r}")
    u = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges[style].items()}
    length, width, r = u["length"], u["width"], u["radius"]
    runs = np.array([u["hood"], u["trunk"], u["ws"], u["rear"]])
    if length - runs.sum() < u["roof"]:
        runs *= (length - u["roof"]) / runs.sum()
    wheel_w = float(rng.uniform(0.17, 0.2)) + 0.15 * (r - 0.28)
    track = width - wheel_w + 2 * float(rng.uniform(0.005, 0.03))
    front_oh, rear_oh = r + u["front_oh"], r + u["rear_oh"]
    head_w, tail_w = float(rng.uniform(0.18, 0.36)), float(rng.uniform(0.14, 0.34))
    head_h, tail_h = float(rng.uniform(0.07, 0.15)), float(rng.uniform(0.07, 0.18))
    body = _random_body_rgb(rng)
    return CarSpec(
        style=style, length_m=length, width_m=width, height_m=u["height"],
        belt_height_m=u["belt"], ground_clearance_m=u["clearance"],
        hood_length_m=float(runs[0]), trunk_length_m=float(runs[1]),
        windshield_run_m=float(runs[2]), rear_window_run_m=float(runs[3]),
        cabin_width_m=width - u["cabin_inset"], pillar_m=float(rng.uniform(0.05, 0.09)),
        bumper_depth_m=float(rng.uniform(0.0, 0.1)),
        wheel_radius_m=r, wheel_width_m=wheel_w, track_m=track,
        wheelbase_m=length - front_oh - rear_oh, axle_offset_m=(rear_oh - front_oh) / 2,
        headlight_width_m=head_w, headlight_height_m=head_h,
        headlight_inset_m=head_w / 2 + float(rng.uniform(0.04, 0.14)),
        headlight_z_m=u["belt"] - head_h / 2 - float(rng.uniform(0.03, 0.12)),
        taillight_width_m=tail_w, taillight_height_m=tail_h,
        taillight_inset_m=tail_w / 2 + float(rng.uniform(0.03, 0.12)),
        taillight_z_m=u["belt"] - tail_h / 2 - float(rng.uniform(0.02, 0.15)),
        mirror_width_m=float(rng.uniform(0.12, 0.21)), mirror_height_m=float(rng.uniform(0.08, 0.13)),
        mirror_depth_m=float(rng.uniform(0.05, 0.09)), mirror_stalk_m=float(rng.uniform(0.02, 0.08)),
        mirror_setback_m=float(runs[2]) * float(rng.uniform(0.15, 0.35)) + 0.05,
        body_rgb=body, window_rgb=_uniform_rgb(rng, (0.03, 0.03, 0.05), (0.2, 0.25, 0.3)),
        wheel_rgb=_uniform_rgb(rng, (0.03,) * 3, (0.13,) * 3, grey=True),
        hub_rgb=_uniform_rgb(rng, (0.2,) * 3, (0.75,) * 3, grey=True),
        headlight_rgb=_uniform_rgb(rng, (0.85, 0.85, 0.7), (1.0, 1.0, 1.0)),
        taillight_rgb=_uniform_rgb(rng, (0.6, 0.0, 0.0), (0.95, 0.15, 0.12)),
        mirror_rgb=body if rng.random() < 0.5 else _uniform_rgb(rng, (0.03,) * 3, (0.3,) * 3, grey=True),
    )


class _Midpoints:
    """An rng stand-in that draws every range's midpoint (and no random colour choice)."""

    def uniform(self, lo, hi, size=None):
        mid = (np.asarray(lo, float) + np.asarray(hi, float)) / 2
        return mid if size is None else np.broadcast_to(mid, (size,)).copy()

    def random(self) -> float:
        return 1.0

    def integers(self, n) -> int:
        return 0


def style_mid_car(style: str) -> CarSpec:
    """The mid-range car of a training style (every proportion at the middle of its
    :data:`TRAINING_RANGES` range): the template library's members (sitl/cars/export_template.py)."""
    if style not in TRAINING_RANGES:
        raise ValueError(f"style must be one of {', '.join(TRAINING_RANGES)}, got {style!r}")
    return random_car(_Midpoints(), style=style)


def _uniform_rgb(rng, lo, hi, grey: bool = False) -> RGB:
    if grey:
        g = float(rng.uniform(lo[0], hi[0]))
        return (g, g, g)
    return tuple(float(rng.uniform(a, b)) for a, b in zip(lo, hi))


def _random_body_rgb(rng) -> RGB:
    """Car paints: greys and whites often, saturated colours otherwise."""
    if rng.random() < 0.4:
        g = float(rng.uniform(0.1, 0.95))
        return (g, g, g)
    rgb = rng.uniform(0.0, 1.0, 3)
    rgb[rng.integers(3)] = rng.uniform(0.5, 1.0)
    return tuple(float(c) for c in np.clip(rgb, 0.0, 1.0))
