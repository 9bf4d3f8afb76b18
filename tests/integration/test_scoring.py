"""Ground-truth scoring of captures (app/sim/scoring.py) on real renders of an evaluation car."""

from __future__ import annotations

import numpy as np
import pytest

from app.sim.scoring import is_converged, not_captured, score_capture, score_labels, totals
from config import load_sim_config, replace_from_dict
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z
from sitl.physics.world import SimWorld

SMALL = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0, "cx_px": 160.0, "cy_px": 120.0}


@pytest.fixture(scope="module")
def world():
    sim = replace_from_dict(load_sim_config(), {"camera": SMALL})
    return SimWorld(sim, "suv_a", start=(8.0, 0.0, np.pi), seed=0)


def camera_facing_wheel(world, distance_m: float, shift_m: float = 0.0) -> Pose:
    """Camera on the car's left (west), level, looking east at wheel_lf from ``distance_m``."""
    wheel = world.car.keypoints_car_m["wheel_lf"]  # car at the origin facing north: car frame = NED
    face_y = wheel[1] - 0.5 * world.car.spec.wheel_width_m
    body = Pose(rot_z(np.pi / 2), np.array([wheel[0] + shift_m, face_y - distance_m, wheel[2]]))
    return T_world_cam(body, 0.0, (0.0, 0.0, 0.0), stabilised=True)


def test_a_centred_wheel_scores_its_true_area_and_converges(world):
    spec = world.car.spec
    Z = 1.1
    expected_pct = 100 * np.pi * spec.wheel_radius_m ** 2 * 160.0 ** 2 / (Z ** 2 * 320 * 240)
    s = score_capture(world, camera_facing_wheel(world, Z), "wheel_lf", expected_pct)
    assert s.visible and s.captured
    # a disc seen face-on, its top partly hidden in the wheel arch (measured 82 %)
    assert 0.6 * expected_pct < s.area_pct < 1.02 * expected_pct
    assert s.centroid_offset < 0.05 and s.converged


def test_off_centre_or_wrong_size_does_not_converge(world):
    spec = world.car.spec
    target = 100 * np.pi * spec.wheel_radius_m ** 2 * 160.0 ** 2 / (1.1 ** 2 * 320 * 240)
    shifted = score_capture(world, camera_facing_wheel(world, 1.1, shift_m=0.25), "wheel_lf", target)
    assert shifted.visible and shifted.centroid_offset > 0.10 and not shifted.converged
    near = score_capture(world, camera_facing_wheel(world, 1.1), "wheel_lf", target)
    far = score_capture(world, camera_facing_wheel(world, 2.2), "wheel_lf", target)
    assert far.area_pct == pytest.approx(near.area_pct / 4, rel=0.15)  # ~ 1 / Z^2 (the arch hides less from afar)
    assert far.centroid_offset < 0.05 and not far.converged
    assert far.area_error_pct == pytest.approx(target - far.area_pct)


def test_the_wrong_side_does_not_see_the_part(world):
    s = score_capture(world, camera_facing_wheel(world, 1.1), "wheel_rf", 10.0)
    assert not s.visible and not s.converged and s.area_pct == 0.0 and s.centroid_offset is None


def test_thresholds_are_the_design_evaluation():
    assert is_converged(10.0 * 1.25, 10.0, 0.10) and not is_converged(10.0 * 1.26, 10.0, 0.0)
    assert is_converged(10.0 * 0.75, 10.0, 0.0) and not is_converged(10.0, 10.0, 0.101)
    assert not is_converged(10.0, 10.0, None)


def test_labels_centroid_offset_is_a_fraction_of_the_half_image():
    cam = PinholeCamera(np.array([[100.0, 0, 50.0], [0, 100.0, 40.0], [0, 0, 1]]), 100, 80)
    labels = np.zeros((80, 100), np.uint8)
    labels[30:50, 65:85] = 7  # centroid (74.5, 39.5): 24.5 px right of cx = 0.49 of the half-width
    s = score_labels(labels, 7, "x", 5.0, cam)
    assert s.area_pct == pytest.approx(5.0) and s.centroid_offset == pytest.approx(0.49)
    with pytest.raises(ValueError, match="area_target_pct"):
        score_labels(labels, 7, "x", 0.0, cam)


def test_totals_count_uncaptured_parts_as_missed_with_their_whole_target():
    cam = PinholeCamera(np.array([[100.0, 0, 50.0], [0, 100.0, 40.0], [0, 0, 1]]), 100, 80)
    labels = np.zeros((80, 100), np.uint8)
    labels[30:50, 40:60] = 3
    hit = score_labels(labels, 3, "wheel_lf", 5.0, cam)
    t = totals([hit, not_captured("mirror_l", 1.0)])
    assert t.parts == 2 and t.converged == 1 and t.convergence_rate == 0.5
    assert t.residual_error_pct == pytest.approx(0.5)  # (0 + 1.0) / 2
