"""Two-view triangulation: exact round trips, bounded noise, and the rejection rules."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z
from control.triangulation import MIN_PARALLAX_DEG, triangulate

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)


def stereo_rig(rng, distance_m=6.0, baseline_m=1.0, n=14):
    """A camera facing a cloud of points ``distance_m`` away and a second one ``baseline_m`` to its right."""
    yaw = rng.uniform(-np.pi, np.pi)
    T_a = T_world_cam(Pose(rot_z(yaw), rng.uniform(-5, 5, 3) * [1, 1, 0] + [0, 0, -1.5]), np.radians(10))
    T_b = Pose(T_a.R, T_a.t + baseline_m * T_a.R[:, 0])
    p_cam = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-0.8, 0.8, n),
                             distance_m + rng.uniform(-1.2, 1.2, n)])
    return T_a, T_b, T_a.apply(p_cam)


def pixels(T_world_cam_: Pose, X, camera=CAM):
    uv, _ = camera.project(T_world_cam_.inverse().apply(X))
    return uv


@pytest.mark.parametrize("seed", range(5))
def test_noise_free_round_trip_is_exact(seed):
    T_a, T_b, X = stereo_rig(np.random.default_rng(seed))
    tri = triangulate(CAM, T_a, T_b, pixels(T_a, X), pixels(T_b, X))
    assert tri.ok.all()
    np.testing.assert_allclose(tri.points_world, X, atol=1e-8)
    assert tri.reprojection_px.max() < 1e-6


@pytest.mark.parametrize("seed", range(3))
def test_pixel_noise_gives_bounded_error(seed):
    rng = np.random.default_rng(seed)
    T_a, T_b, X = stereo_rig(rng, n=200)
    noise = 1.0
    uv_a = pixels(T_a, X) + rng.normal(0, noise, (200, 2))
    uv_b = pixels(T_b, X) + rng.normal(0, noise, (200, 2))
    tri = triangulate(CAM, T_a, T_b, uv_a, uv_b)
    assert tri.ok.mean() > 0.97  # 4 px is ~4 sigma
    err = np.linalg.norm(tri.points_world[tri.ok] - X[tri.ok], axis=1)
    # depth sigma = z^2 sigma_px / (f b): ~0.16 m at 7.2 m (the farthest), ~0.11 m at 6 m
    assert np.median(err) < 0.15 and err.max() < 0.8
    # the refinement lowers the reprojection error of the linear solution
    lin = triangulate(CAM, T_a, T_b, uv_a, uv_b, refine=False)
    assert np.mean(tri.reprojection_px) < np.mean(lin.reprojection_px)


@pytest.mark.parametrize("baseline_m", [0.0, 0.01])
def test_degenerate_baseline_is_rejected(baseline_m):
    T_a, T_b, X = stereo_rig(np.random.default_rng(1), distance_m=8.0, baseline_m=baseline_m)
    tri = triangulate(CAM, T_a, T_b, pixels(T_a, X), pixels(T_b, X))
    assert not tri.ok.any()
    assert np.isnan(tri.points_world).all()
    assert np.nanmax(tri.parallax_deg) < MIN_PARALLAX_DEG


def test_points_behind_the_cameras_are_rejected():
    T_a, T_b, X = stereo_rig(np.random.default_rng(2))
    behind = T_a.apply(-T_a.inverse().apply(X))  # mirrored through camera a's centre
    uv = [(CAM.K @ (p / p[2]))[:2] for p in T_a.inverse().apply(behind)]
    uv_b = [(CAM.K @ (p / p[2]))[:2] for p in T_b.inverse().apply(behind)]
    tri = triangulate(CAM, T_a, T_b, np.array(uv), np.array(uv_b))
    assert not tri.ok.any()


def test_wrong_correspondences_and_missing_pixels_are_rejected():
    T_a, T_b, X = stereo_rig(np.random.default_rng(3))
    uv_a, uv_b = pixels(T_a, X), pixels(T_b, X)
    uv_b[[0, 1]] = uv_b[[1, 0]] + [0.0, 25.0]  # swapped and off the epipolar line
    uv_a[5] = np.nan
    tri = triangulate(CAM, T_a, T_b, uv_a, uv_b)
    assert not tri.ok[[0, 1, 5]].any()
    assert tri.ok[2:5].all() and tri.ok[6:].all()
    d = tri.as_dict([f"k{i}" for i in range(len(X))])
    assert set(d) == {f"k{i}" for i in range(len(X))} - {"k0", "k1", "k5"}


def test_distorted_camera_round_trip():
    cam = PinholeCamera.from_intrinsics(400, 405, 318, 243, 640, 480, (-0.28, 0.09, 0.001, -0.0005, 0.0))
    T_a, T_b, X = stereo_rig(np.random.default_rng(4))

    def proj(T):
        p = T.inverse().apply(X)
        return cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.distortion)[0].reshape(-1, 2)

    tri = triangulate(cam, T_a, T_b, proj(T_a), proj(T_b))
    assert tri.ok.all()
    np.testing.assert_allclose(tri.points_world, X, atol=1e-4)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="uv_a"):
        triangulate(CAM, Pose.identity(), Pose.identity(), np.zeros((3, 2)), np.zeros((4, 2)))


def test_many_views_round_trip_is_exact_and_reports_the_widest_parallax():
    from control.triangulation import triangulate_views
    rng = np.random.default_rng(3)
    T_a, T_b, X = stereo_rig(rng, baseline_m=0.5, n=1)
    T_c = Pose(T_a.R, T_a.t + 3.0 * T_a.R[:, 0])
    views = [T_a, T_b, T_c]
    uv = np.vstack([pixels(T, X) for T in views])
    res = triangulate_views(CAM, views, uv)
    assert res.ok and res.n_views == 3
    np.testing.assert_allclose(res.point_world, X[0], atol=1e-8)
    rays = [X[0] - T.t for T in (T_a, T_c)]
    widest = np.degrees(np.arccos(rays[0] @ rays[1] / np.linalg.norm(rays[0]) / np.linalg.norm(rays[1])))
    assert res.parallax_deg == pytest.approx(widest, abs=1e-6)


def test_many_views_with_pose_noise_beat_the_first_short_baseline():
    # What the mission's re-estimation relies on: a keypoint triangulated from a 0.5 m
    # baseline at 6 m, then seen from 20 more places along 3 m, with noisy poses (0.02 m,
    # 0.3 deg yaw: the simulator's default odometry noise) and 0.5 px pixel noise.
    from control.triangulation import triangulate_views
    errs_two, errs_many = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        T_a, _, X = stereo_rig(rng, baseline_m=0.5, n=1)
        truth = [Pose(T_a.R, T_a.t + s * T_a.R[:, 0]) for s in np.r_[0.0, 0.5, np.linspace(0.6, 3.0, 20)]]
        noisy = [Pose(rot_z(np.radians(rng.normal(0, 0.3))) @ T.R, T.t + rng.normal(0, 0.02, 3)) for T in truth]
        uv = np.vstack([pixels(T, X) for T in truth]) + rng.normal(0, 0.5, (len(truth), 2))
        two = triangulate(CAM, noisy[0], noisy[1], uv[:1], uv[1:2], max_reprojection_px=50)
        many = triangulate_views(CAM, noisy, uv, max_reprojection_px=50)
        assert many.ok
        errs_two.append(np.linalg.norm(two.points_world[0] - X[0]))
        errs_many.append(np.linalg.norm(many.point_world - X[0]))
    assert np.median(errs_many) < 0.4 * np.median(errs_two)
    assert max(errs_many) < 0.3


def test_many_views_drop_a_wrong_view_and_reject_too_little_parallax():
    from control.triangulation import triangulate_views
    rng = np.random.default_rng(5)
    T_a, T_b, X = stereo_rig(rng, baseline_m=1.0, n=1)
    views = [T_a, T_b, Pose(T_a.R, T_a.t + 2.0 * T_a.R[:, 0]), Pose(T_a.R, T_a.t + 0.3 * T_a.R[:, 0])]
    uv = np.vstack([pixels(T, X) for T in views])
    uv[3] += [40.0, -30.0]  # a wrong detection in one view
    res = triangulate_views(CAM, views, uv)
    assert res.ok and res.used.tolist() == [True, True, True, False]
    np.testing.assert_allclose(res.point_world, X[0], atol=1e-6)
    same_place = [T_a, Pose(T_a.R, T_a.t + 0.01 * T_a.R[:, 0])]
    flat = triangulate_views(CAM, same_place, np.vstack([pixels(T, X) for T in same_place]))
    assert not flat.ok and np.isnan(flat.point_world).all()
    uv[1] = np.nan
    assert triangulate_views(CAM, views, uv).used[1] == False  # noqa: E712
    with pytest.raises(ValueError, match="one row per view"):
        triangulate_views(CAM, views, uv[:2])


def test_one_singular_system_does_not_fail_the_others():
    """A batched solve raised LinAlgError for every point when one point's normal equations were singular
    (it ended a CNN flight's mission in Part-IBVS); now that point gets no step and the others theirs."""
    from control.triangulation import _solve_each

    rng = np.random.default_rng(0)
    good = rng.normal(size=(4, 3, 3)) + 3 * np.eye(3)
    b = rng.normal(size=(5, 3))
    A = np.concatenate([good[:2], np.ones((1, 3, 3)), good[2:]])  # the middle one is singular
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(A, b[..., None])
    x = _solve_each(A, b)
    assert np.isnan(x[2]).all()
    keep = [0, 1, 3, 4]
    assert np.array_equal(x[keep], np.linalg.solve(A[keep], b[keep][..., None])[..., 0])
    assert np.array_equal(_solve_each(good, b[:4]), np.linalg.solve(good, b[:4][..., None])[..., 0])
