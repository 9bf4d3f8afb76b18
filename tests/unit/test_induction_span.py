"""An induction whose inliers lie close together horizontally does not pin the car's yaw and is refused
(mission/car_estimate.py ``fit_template``, ``induction.min_span_m``).

The cause (issue 13, ``--random-cars 24 --seed 2000`` car 19, a low sports car): the first induction
came from three triangulated keypoints, RANSAC kept two of them (mirror_r and wheel_rf, 0.35 m apart
horizontally, wheel_rf triangulated at ground level) and placed the car 156 deg turned, its residual
0.056 m; the right side's three parts were then lost within 7 s each. Those are the points below."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control.pose_induction import induce_vantage_poses
from control.template_library import load_template
from mission.car_estimate import fit_template, inlier_span_m
from mission.plan import load_mission

SPORTS_19 = {"mirror_r": np.array([-2.1291, 6.5621, -0.4682]),
             "wheel_rf": np.array([-2.3968, 6.7866, 0.3034]),
             "windshield_ur": np.array([-0.2906, 6.1553, -1.0737])}


def _config():
    return load_mission()[1].induction


def test_the_sports_cars_two_close_inliers_are_refused_as_an_unpinned_yaw():
    c = _config()
    assert c.min_span_m == pytest.approx(1.0)
    induction, event = fit_template(induce_vantage_poses, SPORTS_19, {}, c, np.random.default_rng(0))
    assert induction is None
    kind, data = event
    assert kind == "induction_failed" and "min_span_m" in data["reason"] and "yaw is not pinned" in data["reason"]
    assert data["span_m"] < 0.5 and len(data["inliers"]) == 2


def test_without_the_check_the_same_points_place_the_car_turned_round():
    """What min_span_m 0 (no check) gives on those points: a fit within max_residual_m, the car's yaw
    about 156 deg off the ~3 deg the later inductions of that flight agreed on."""
    c = dataclasses.replace(_config(), min_span_m=0.0)
    induction, event = fit_template(induce_vantage_poses, SPORTS_19, {}, c, np.random.default_rng(0))
    assert event is None and induction.residual_m < c.max_residual_m
    assert abs(np.degrees(induction.T_world_template.yaw)) > 90


def test_two_wheels_of_a_side_pin_the_yaw_and_are_kept():
    """A side's two wheels (2.5-3 m apart) are a well-posed induction even as the only inliers."""
    kp = load_template("car_template").keypoints
    points = {n: kp[n] + np.array([4.0, -1.0, 0.0]) for n in ("wheel_lf", "wheel_lb", "mirror_l")}
    induction, event = fit_template(induce_vantage_poses, points, {}, _config(), np.random.default_rng(0))
    assert event is None and induction is not None
    assert inlier_span_m(points, induction.inliers) > 2.0


def test_span_counts_only_inliers_horizontally():
    pts = {"a": np.zeros(3), "b": np.array([0.0, 0.0, -3.0]), "c": np.array([3.0, 4.0, 0.0])}
    assert inlier_span_m(pts, {"a": True, "b": True, "c": False}) == 0.0
    assert inlier_span_m(pts, {"a": True, "b": True, "c": True}) == pytest.approx(5.0)
    assert inlier_span_m(pts, {"a": True}) == 0.0
