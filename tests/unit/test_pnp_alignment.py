"""PnP (SQPnP, RANSAC), the yaw-constrained similarity fit, the axis protocol and eq. 2."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.alignment import (AxisRule, axis_protocol_frame, fit_similarity_yaw, induce_pose,
                               longest_side_scale)
from control.geometry import PinholeCamera, Pose, T_world_cam, euler_to_R, rot_z, so3_log
from control.pnp import solve_pnp
from sitl.cars.car import build_car, load_car

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)
TEMPLATE_KP = build_car(load_car("template")).keypoints_car_m


def angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.linalg.norm(so3_log(Ra.T @ Rb))))


def camera_looking_at_car(yaw, distance_m, height_m, tilt_deg=10.0, roll=0.0):
    pos = np.array([-distance_m * np.cos(yaw), -distance_m * np.sin(yaw), -height_m])
    T = T_world_cam(Pose(euler_to_R(roll, 0.0, yaw), pos), np.radians(tilt_deg), stabilised=False)
    return T


@settings(max_examples=40, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), distance=st.floats(4.0, 12.0), height=st.floats(0.5, 4.0),
       tilt=st.floats(-5.0, 40.0), roll=st.floats(-0.2, 0.2))
def test_pnp_recovers_random_poses(yaw, distance, height, tilt, roll):
    T = camera_looking_at_car(yaw, distance, height, tilt, roll)
    X = np.stack(list(TEMPLATE_KP.values()))
    uv, in_front = CAM.project(T.inverse().apply(X))
    assert in_front.all()
    res = solve_pnp(CAM, X, uv)
    assert np.linalg.norm(res.T_obj_cam.t - T.t) < 1e-6
    assert angle_deg(res.T_obj_cam.R, T.R) < 1e-5
    assert res.inliers.all() and res.reprojection_px < 1e-6


def test_ransac_survives_outliers():
    rng = np.random.default_rng(7)
    T = camera_looking_at_car(0.7, 7.0, 2.0)
    X = np.stack(list(TEMPLATE_KP.values()))
    uv = CAM.project(T.inverse().apply(X))[0] + rng.normal(0, 0.5, (14, 2))
    bad = [2, 6, 11]
    uv[bad] += rng.uniform(40, 80, (3, 2)) * rng.choice([-1, 1], (3, 2))
    plain = solve_pnp(CAM, X, uv)
    robust = solve_pnp(CAM, X, uv, ransac=True, rng=np.random.default_rng(0))
    assert not robust.inliers[bad].any() and robust.inliers.sum() == 11
    assert np.linalg.norm(robust.T_obj_cam.t - T.t) < 0.05
    assert angle_deg(robust.T_obj_cam.R, T.R) < 0.5
    assert np.linalg.norm(plain.T_obj_cam.t - T.t) > 3 * np.linalg.norm(robust.T_obj_cam.t - T.t)
    assert robust.reprojection_px < 1.5


def test_pnp_ignores_missing_rows_and_needs_four_points():
    T = camera_looking_at_car(-1.2, 6.0, 1.5)
    X = np.stack(list(TEMPLATE_KP.values()))
    uv = CAM.project(T.inverse().apply(X))[0]
    uv[3:10] = np.nan
    res = solve_pnp(CAM, X, uv)
    assert np.linalg.norm(res.T_obj_cam.t - T.t) < 1e-6
    assert res.inliers.tolist() == [True] * 3 + [False] * 7 + [True] * 4
    with pytest.raises(ValueError, match=">= 4"):
        solve_pnp(CAM, X[:3], uv[:3])


@pytest.mark.parametrize("seed", range(4))
def test_similarity_recovers_scale_yaw_translation_with_outliers(seed):
    rng = np.random.default_rng(seed)
    src = np.stack(list(TEMPLATE_KP.values()))
    s, yaw, t = rng.uniform(0.75, 1.25), rng.uniform(-np.pi, np.pi), rng.uniform(-10, 10, 3)
    dst = s * src @ rot_z(yaw).T + t + rng.normal(0, 0.01, src.shape)
    bad = rng.choice(14, 3, replace=False)
    dst[bad] += rng.normal(0, 1.0, (3, 3)) + np.sign(rng.normal(size=(3, 3)))
    fit = fit_similarity_yaw(src, dst, rng=rng)
    assert abs(fit.scale - s) < 0.01
    assert abs(np.degrees(np.angle(np.exp(1j * (fit.yaw_rad - yaw))))) < 0.5
    np.testing.assert_allclose(fit.t, t, atol=0.05)
    assert not fit.inliers[bad].any() and fit.inliers.sum() == 11
    pose, scale = fit.as_pose_and_scale()
    np.testing.assert_allclose(pose.apply(scale * src[0]), fit.apply(src[0]))


def test_similarity_least_squares_is_exact_and_honours_weights():
    src = np.stack(list(TEMPLATE_KP.values()))
    dst = 1.1 * src @ rot_z(2.0).T + [3.0, -1.0, 0.2]
    dst[0] += [5.0, 0.0, 0.0]
    w = np.ones(14)
    w[0] = 0.0
    fit = fit_similarity_yaw(src, dst, weights=w, ransac=False)
    assert fit.scale == pytest.approx(1.1) and fit.yaw_rad == pytest.approx(2.0)
    np.testing.assert_allclose(fit.t, [3.0, -1.0, 0.2], atol=1e-9)
    with pytest.raises(ValueError, match=">= 2"):
        fit_similarity_yaw(src[:1], dst[:1])


CARS_AT = [("template", (2.0, -3.0, 0.4)), ("van_a", (-7.0, 5.0, -2.3)), ("compact", (0.0, 0.0, 3.0))]


def keypoints_in_world(name, pose):
    n, e, yaw = pose
    T = Pose(rot_z(yaw), (n, e, 0.0))
    kp = build_car(load_car(name)).keypoints_car_m
    return T, {k: T.apply(v) for k, v in kp.items()}


@pytest.mark.parametrize("gravity", [True, False])
def test_axis_protocol_gives_the_same_canonical_frame_on_different_cars(gravity):
    frames = []
    for name, pose in CARS_AT:
        T_world_car, pts = keypoints_in_world(name, pose)
        T_world_v = axis_protocol_frame(pts, gravity=gravity)
        np.testing.assert_allclose(T_world_v.t, pts["wheel_rf"], atol=1e-12)  # origin: right front wheel
        frames.append(T_world_car.R.T @ T_world_v.R)  # the canonical axes in the car's own frame
    for R in frames:
        # x toward the left front wheel (car -y), y toward the right rear wheel (car -x), z up
        np.testing.assert_allclose(R, [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-9)


@pytest.mark.parametrize("seen", [
    {"wheel_rf", "wheel_rb", "mirror_r"},  # right side
    {"wheel_lf", "wheel_lb"},  # left side
    {"headlight_l", "headlight_r", "windshield_ul"},  # front
    {"taillight_l", "taillight_r"},  # back
])
def test_axis_protocol_fallbacks_keep_the_canonical_axes(seen):
    T_world_car, pts = keypoints_in_world("van_a", CARS_AT[1][1])
    T_world_v = axis_protocol_frame({k: pts[k] for k in seen})
    np.testing.assert_allclose(T_world_car.R.T @ T_world_v.R, [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-9)
    assert axis_protocol_frame({k: pts[k] for k in ["mirror_l", "wheel_rb"]}) is None


def test_axis_rule_needs_horizontal_separation():
    rule = AxisRule("a", ("a", "b"))
    assert axis_protocol_frame({"a": np.zeros(3), "b": np.array([0.0, 0.05, -1.0])}, [rule]) is None


def test_eq2_by_hand():
    # X's canonical frame: 1 m north of X's origin, turned 90 deg; Y's canonical frame is Y itself.
    T_v_X = Pose(rot_z(np.pi / 2), (1.0, 0.0, 0.0)).inverse()
    F_Y = Pose(rot_z(0.3), (2.0, 0.0, -1.0))
    F_X = induce_pose(T_v_X, Pose.identity(), F_Y)
    # a point 2 m along canonical x lies 2 m along X's y, from (1, 0, 0): (1, 2, -1)
    np.testing.assert_allclose(F_X.t, [1.0, 2.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(F_X.R, rot_z(np.pi / 2 + 0.3), atol=1e-12)
    # a 1.5x larger car: the canonical translation stretches, the rotation does not
    F_X2 = induce_pose(T_v_X, Pose.identity(), F_Y, scale=1.5)
    np.testing.assert_allclose(F_X2.t, [1.0, 3.0, -1.5], atol=1e-12)
    np.testing.assert_allclose(F_X2.R, F_X.R)


def test_longest_side_scale():
    y = {"a": np.zeros(3), "b": np.array([2.0, 0, 0]), "c": np.array([0, 1.0, 0])}
    x = {"a": np.zeros(3), "b": np.array([3.0, 0, 0]), "c": np.array([0, 5.0, 0])}  # b-c longest in x
    assert longest_side_scale(x, y) == pytest.approx(np.hypot(3, 5) / np.hypot(2, 1))


def test_refinement_on_the_views_beats_the_3d_fit_for_an_exact_template():
    """With the template's true shape, fitting the pixels (ML) beats fitting the triangulated points."""
    from control.alignment import refine_similarity_on_views
    from control.triangulation import triangulate

    src = np.stack(list(TEMPLATE_KP.values()))
    errs_3d, errs_views = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        s, yaw, t = 1.08, rng.uniform(-np.pi, np.pi), np.array([1.0, -2.0, 0.0])
        dst_true = s * src @ rot_z(yaw).T + t
        T_a = camera_looking_at_car(rng.uniform(-0.6, 0.6), 8.0, 1.8)
        T_b = Pose(T_a.R, T_a.t + T_a.R[:, 0])
        uv_a, uv_b = (CAM.project(T.inverse().apply(dst_true))[0] + rng.normal(0, 1.0, (14, 2))
                      for T in (T_a, T_b))
        tri = triangulate(CAM, T_a, T_b, uv_a, uv_b)
        fit = fit_similarity_yaw(src[tri.ok], tri.points_world[tri.ok], rng=rng)
        refined = refine_similarity_on_views(fit, src[tri.ok], tri.points_world[tri.ok],
                                             [(T_a, uv_a[tri.ok]), (T_b, uv_b[tri.ok])], CAM)
        errs_3d.append(np.abs(fit.apply(src) - dst_true).max())
        errs_views.append(np.abs(refined.apply(src) - dst_true).max())
    assert np.mean(errs_views) < 0.8 * np.mean(errs_3d)
