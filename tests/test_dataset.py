"""The synthetic training set: viewpoint sampler (no rendering) and `dataset synth` end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.geometry import R_to_euler
from sitl.viewpoints import (MIN_CLEARANCE_M, MIN_HEIGHT_M, CarExtent, ViewGrid, ViewJitter,
                             ViewRequest, ViewSampler, footprint_distance_m, grid_subsample, plan_views,
                             ray_distance_for_clearance)

TILT_RAD = math.radians(10.0)
FOV_RAD = (2 * math.atan(320 / 320), 2 * math.atan(240 / 320))  # the default 640x480, fx = fy = 320


def box_extent(half_l=2.3, half_w=0.95, height=1.45) -> CarExtent:
    """A box-shaped car: exact signed distance to the box, 14 keypoints on its faces."""
    half = np.array([half_l, half_w, height / 2])
    centre = np.array([0.0, 0.0, -height / 2])

    def distance(p):
        q = np.abs(np.asarray(p, float) - centre) - half
        return float(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))

    rng = np.random.default_rng(1)
    faces = rng.uniform(-1, 1, (14, 3)) * half
    faces[:, 0] = np.where(np.arange(14) % 2, half_l, -half_l)  # on the front or back face
    return CarExtent(half_l, half_w, height, faces + centre, tuple(f"kp{i}" for i in range(14)), distance)


def sampler(jitter=ViewJitter(), extent=None) -> ViewSampler:
    return ViewSampler(extent or box_extent(), TILT_RAD, *FOV_RAD, jitter=jitter)


# --- viewpoint sampler -------------------------------------------------------------------------


def test_grid_covers_every_yaw_height_and_distance_without_jitter():
    grid, ext = ViewGrid(), box_extent()
    s = sampler(ViewJitter(0.0, 0.0, 0.0, 0.0), ext)
    rng = np.random.default_rng(0)
    seen = set()
    for flat in range(grid.size):
        v = s.grid_view(flat, rng)
        p = v.T_car_cam.t
        azimuth = round(math.degrees(math.atan2(p[1], p[0])) % 360, 6)
        clearance = footprint_distance_m(p[0], p[1], ext.half_length_m, ext.half_width_m)
        seen.add((azimuth, round(-p[2], 6), round(clearance / ext.half_length_m, 6)))
        roll, pitch, _ = R_to_euler(v.T_car_cam.R @ np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0]]).T)
        assert abs(pitch + TILT_RAD) < 1e-9 and abs(roll) < 1e-9  # the mount's tilt, no roll
        forward = v.T_car_cam.R[:, 2]
        to_car = -p[:2] / np.linalg.norm(p[:2])
        assert forward[:2] @ to_car / np.linalg.norm(forward[:2]) > 0.9999  # yawed at the car
    expected = {(round(360 * i / 32, 6), h, d) for i in range(32) for h in grid.heights_m
                for d in grid.distances_half_lengths}
    assert seen == expected and len(seen) == 576


def test_grid_views_are_jittered_but_stay_near_their_grid_point():
    grid, ext = ViewGrid(), box_extent()
    jit = sampler()  # default jitter
    rng = np.random.default_rng(3)
    for flat in (0, 17, 300, 575):
        a = jit.grid_view(flat, rng).T_car_cam
        b = sampler(ViewJitter(0.0, 0.0, 0.0, 0.0), ext).grid_view(flat, rng).T_car_cam
        assert 0 < np.abs(a.t - b.t).max() <= ViewJitter().position_m + 1e-12
        angle = math.degrees(math.acos(np.clip((np.trace(a.R.T @ b.R) - 1) / 2, -1, 1)))
        assert 0 < angle < 4.0


@pytest.mark.parametrize("kind", ["oblique", "closeup"])
def test_random_views_are_outside_the_car_above_ground_and_aimed_into_the_image(kind):
    ext = box_extent()
    s = sampler(extent=ext)
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = s.sample(ViewRequest(kind), rng)
        p = v.T_car_cam.t
        assert -p[2] >= MIN_HEIGHT_M - 1e-12 and ext.distance_to_hull_m(p) >= MIN_CLEARANCE_M
        p_cam = v.T_car_cam.inverse() @ v.aim_car_m
        assert p_cam[2] > 0 and abs(p_cam[0] / p_cam[2]) < 1.0 and abs(p_cam[1] / p_cam[2]) < 0.75
        if kind == "closeup":
            k = ext.keypoint_names.index(v.keypoint)
            assert 0.3 < np.linalg.norm(p - ext.keypoints_car_m[k]) < 1.75


def test_a_car_bigger_than_the_close_up_range_still_gets_valid_views():
    ext = box_extent(half_l=3.7, half_w=1.3, height=3.1)  # a van
    s = sampler(extent=ext)
    rng = np.random.default_rng(2)
    views = [s.sample(ViewRequest(k), rng) for k in ("oblique", "closeup") * 30]
    assert all(ext.distance_to_hull_m(v.T_car_cam.t) >= MIN_CLEARANCE_M for v in views)


def test_unknown_view_kind_is_an_error():
    with pytest.raises(ValueError, match="unknown view kind 'top'"):
        sampler().sample(ViewRequest("top"), np.random.default_rng(0))


def test_ray_distance_gives_the_requested_footprint_clearance():
    for phi in np.linspace(-math.pi, math.pi, 37):
        r = ray_distance_for_clearance(phi, 1.7, 2.3, 0.9)
        assert footprint_distance_m(r * math.cos(phi), r * math.sin(phi), 2.3, 0.9) == pytest.approx(1.7, abs=1e-9)


# --- planning ----------------------------------------------------------------------------------


@pytest.mark.parametrize("count", [1, 7, 100, 576, 2000])
def test_plan_proportions_and_grid_subsample(count):
    plan = plan_views(count, np.random.default_rng(0))
    kinds = [r.kind for r in plan]
    assert len(plan) == count
    assert kinds.count("grid") == round(0.6 * count) and kinds.count("oblique") == round(0.2 * count)
    grid_idx = [r.grid_index for r in plan if r.kind == "grid"]
    assert all(0 <= i < 576 for i in grid_idx)
    if len(grid_idx) <= 576:
        assert len(set(grid_idx)) == len(grid_idx)  # no grid point twice before the grid is used up


def test_grid_subsample_is_even_over_yaw_height_and_distance():
    grid = ViewGrid()
    idx = grid_subsample(96, np.random.default_rng(5), grid)
    yaw, height, dist = np.array([grid.index(int(i)) for i in idx]).T
    assert np.bincount(yaw, minlength=32).tolist() == [3] * 32
    assert np.bincount(height, minlength=6).tolist() == [16] * 6
    assert np.bincount(dist, minlength=3).tolist() == [32] * 3 and len(set(idx.tolist())) == 96
    full = grid_subsample(2 * 576 + 10, np.random.default_rng(5), grid)
    assert np.bincount(full, minlength=576).min() >= 2


def test_plan_without_grid_is_random_views_only_and_plans_are_seeded():
    plan = plan_views(50, np.random.default_rng(1), use_grid=False)
    assert {r.kind for r in plan} == {"oblique", "closeup"}
    assert plan_views(50, np.random.default_rng(4)) == plan_views(50, np.random.default_rng(4))
    with pytest.raises(ValueError, match="count must be at least 1"):
        plan_views(0, np.random.default_rng(0))
