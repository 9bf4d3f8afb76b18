"""The template library (control/template_library.py): the fit keeps the member that explains the
keypoints best, by a robust cost over all of them; the mission's ``induction.templates`` names them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control.geometry import rot_z
from control.pose_induction import induce_vantage_poses
from control.template_library import DEFAULT_TEMPLATE, fit_library, load_template, robust_cost
from mission.plan import InductionConfig

LIBRARY = (DEFAULT_TEMPLATE, "sedan", "hatchback", "suv", "van", "pickup")
FRONT = ("headlight_l", "headlight_r", "mirror_l", "mirror_r", "wheel_rf", "windshield_ul", "windshield_ur")


def placed(member: str, scale=1.05, yaw=0.7, t=(3.0, -2.0, 0.0), names=FRONT) -> dict:
    """A member's keypoints, scaled, turned and moved into a world: a car of exactly that shape."""
    kp = load_template(member).keypoints
    return {n: scale * rot_z(yaw) @ kp[n] + np.asarray(t) for n in names}


def test_a_van_is_fitted_by_the_van_member_and_the_sedan_template_misplaces_it():
    """The cause (issue 13, random vans): from the front the sedan template explains at most a few of a
    van's keypoints, and its placement puts the other parts far off; the library's van explains all."""
    points = placed("van")
    alone = induce_vantage_poses(points, load_template(DEFAULT_TEMPLATE))
    lib = fit_library(induce_vantage_poses, points, LIBRARY)
    assert lib.template is load_template("van") and all(lib.inliers.values())
    assert sum(alone.inliers.values()) < len(FRONT)
    assert robust_cost(lib, points) < 1e-6 < robust_cost(alone, points)
    assert lib.scale == pytest.approx(1.05) and lib.T_world_template.yaw == pytest.approx(0.7)
    truth = placed("van", names=tuple(load_template("van").keypoints))
    err = lambda ind: np.mean([np.linalg.norm(ind.template_to_world(ind.template.keypoints[n]) - p)  # noqa: E731
                               for n, p in truth.items()])
    assert err(lib) < 1e-6 and err(alone) > 0.3


def test_every_member_fits_a_car_of_its_own_shape():
    for member in LIBRARY[1:]:
        assert fit_library(induce_vantage_poses, placed(member), LIBRARY).template is load_template(member)


def test_the_cost_weighs_each_keypoint_by_its_weight():
    points = placed("suv")
    ind = induce_vantage_poses(points, load_template("sedan"))
    base = robust_cost(ind, points)
    assert base > 0 and robust_cost(ind, points, {n: 2.0 for n in points}) == pytest.approx(2 * base)


def test_no_member_fitting_raises_the_fit_error():
    two_far = {"headlight_l": np.zeros(3), "headlight_r": np.array([0.0, 40.0, 0.0])}  # scale 20: out of range
    with pytest.raises(ValueError, match="scale_range|two points"):
        fit_library(induce_vantage_poses, {**two_far, "mirror_l": np.array([5.0, 5.0, 0.0])}, LIBRARY)


def test_the_mission_names_its_templates_and_an_unknown_one_is_refused_naming_the_known():
    assert InductionConfig().templates == (DEFAULT_TEMPLATE,)  # the default: the sedan template alone
    with pytest.raises(ValueError, match=r"no config/templates/bus.yaml \(known: car_template, .*van"):
        InductionConfig(templates=("car_template", "bus"))
    with pytest.raises(ValueError, match="at least one"):
        InductionConfig(templates=())


def test_the_mission_reads_its_library_when_built_not_in_the_step_that_induces():
    """Parsing the six member YAMLs took ~0.55 s inside the inducing step (a watchdog trip on ArduCopter SITL
    with a CPU hog); a built mission's car estimate already holds them."""
    from mission.car_estimate import CarEstimate
    from mission.plan import load_mission

    plan, cfg = load_mission()
    templates = cfg.induction.templates
    assert len(templates) > 1 and cfg.induction.method == "similarity"  # the shipped mission fits a library
    load_template.cache_clear()
    CarEstimate(plan, cfg, None, None, np.random.default_rng(0), lambda *a, **k: None, None)
    assert load_template.cache_info().currsize == len(templates)
    one = dataclasses.replace(cfg, induction=dataclasses.replace(cfg.induction, templates=("car_template",)))
    load_template.cache_clear()
    CarEstimate(plan, one, None, None, np.random.default_rng(0), lambda *a, **k: None, None)
    assert load_template.cache_info().currsize == 0  # one template: the controllers' own, nothing to read
