"""The template library: pose induction fits several template cars and keeps the one that explains the
reconstructed keypoints best.

One uniformly scaled template cannot stand for every car: a tall flat-fronted van's headlights, mirrors
and windshield corners admit no similarity placement of the sedan template that explains more than two
of them, and the placement then follows whichever pair RANSAC drew. The library holds the mid-range car
of each training style (config/templates/<style>.yaml, written by ``python -m sitl.cars.export_template
--styles``; never an evaluation car), and the mission's ``induction.templates`` names which the fit
tries. Each member is fitted as before (``control.pose_induction.induce_vantage_poses``); the one with the
smallest robust cost over all the fitted keypoints wins, a Cauchy loss ``sum w log(1 + (e / T)^2)`` of
each keypoint's distance ``e`` to the placed member's, ``T`` the fit's outlier distance: a member that
nearly explains the points it does not count as inliers beats one that misses them by metres.

Measured on exact keypoints by ``python -m app.evaluation.bench_templates`` (its docstring has the figures).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from config import config_path
from .alignment import RANSAC_THRESHOLD_M
from .pose_induction import TemplateModel

DEFAULT_TEMPLATE = "car_template"


def template_path(name: str):
    return config_path(f"templates/{name}.yaml")


@lru_cache(maxsize=None)
def load_template(name: str) -> TemplateModel:
    """A library member by name (config/templates/NAME.yaml), loaded once."""
    return TemplateModel.load(template_path(name))


def robust_cost(induction, points: dict, weights: dict | None = None, scale_m: float = RANSAC_THRESHOLD_M) -> float:
    """The Cauchy cost of ``points`` (name -> world point) against the placed template's keypoints."""
    kp = induction.template.keypoints
    names = [n for n in points if n in kp]
    placed = induction.template_to_world(np.array([kp[n] for n in names]))
    e = np.linalg.norm(placed - np.array([points[n] for n in names], float), axis=1)
    w = np.array([1.0 if weights is None else float(weights.get(n, 1.0)) for n in names])
    return float(np.sum(w * np.log1p((e / scale_m) ** 2)))


def fit_library(induce, points: dict, names: tuple[str, ...], **kwargs):
    """The best-fitting member's induction (``induce(points, template=member, **kwargs)`` for each member of
    ``names``, first of equals kept), or raises the last member's ValueError when none fits."""
    best, error = None, None
    for name in names:
        try:
            induction = induce(points, template=load_template(name), **kwargs)
        except ValueError as exc:
            error = exc
            continue
        cost = robust_cost(induction, points, kwargs.get("weights"))
        if best is None or cost < best[0]:
            best = (cost, induction)
    if best is None:
        raise error
    return best[1]
