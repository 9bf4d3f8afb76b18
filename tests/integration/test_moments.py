"""Moment features and their interaction matrices, checked against finite differences of real renders."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from config import WorldConfig  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z, so3_exp  # noqa: E402
from control.moments import (MomentFeatures, NormalisedMomentFeatures, area_pct, area_to_pct,  # noqa: E402
                             depth_from_area, pct_to_area, plane_from_depth)
from sitl.cars.car import build_car, load_car  # noqa: E402
from config.category import car_category  # noqa: E402
from sitl.render.render import SceneRenderer  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)
H_TRANS_M, H_ROT_RAD = 0.04, 0.015
# worst |L - fd| per row over the row's largest entry: pixel quantisation and the tyre's tread
# (a wheel is a cylinder, not a plane) leave ~0.1 here
ROW_TOL = 0.15
# (car, part, camera offset from the part's keypoint (north, east, down), yaw of the camera's body, variant)
VIEWS = [("template", "wheel_rf", (-0.5, 3.0, -0.35), -np.pi / 2),   # fronto-parallel, off-centre
         ("sedan", "wheel_rb", (0.4, 2.6, -0.5), -np.pi / 2 - 0.35),   # oblique plane (A != 0)
         ("van_a", "wheel_lf", (0.3, -3.2, -0.45), np.pi / 2 + 0.2)]


@pytest.fixture(scope="module")
def renders():
    """(renderer, data, instance id, T_world_cam) per view."""
    out, cat = [], car_category()
    for car_name, part, off, yaw in VIEWS:
        car = build_car(load_car(car_name))
        scene = build_scene(car, (0.0, 0.0, 0.0), WorldConfig(), CAM, clutter=False)
        p = car.keypoints_car_m[part] + np.asarray(off)
        out.append((SceneRenderer(scene), scene.make_data(), cat.instance_id(part),
                    T_world_cam(Pose(rot_z(yaw), p), 0.0)))
    yield out
    for r, *_ in out:
        r.close()


def _observe(rig, T):
    r, data, iid, _ = rig
    f = r.render(data, T, what=("labels", "depth"))
    mask = f.labels == iid
    return mask, f.depth


def _moved(T: Pose, dof: int, h: float) -> Pose:
    """The camera moved by ``h`` along twist axis ``dof`` (v_x, v_y, v_z, w_x, w_y, w_z), in its own frame."""
    tw = np.zeros(6)
    tw[dof] = h
    return T @ Pose(so3_exp(tw[3:]), tw[:3])


def _finite_difference(rig, make_features):
    """(3, 6) central differences (s(+h) - s(-h)) / 2h of the rendered features."""
    T = rig[3]
    cols = []
    for dof in range(6):
        h = H_TRANS_M if dof < 3 else H_ROT_RAD
        s_p = make_features(_observe(rig, _moved(T, dof, h))[0]).as_array()
        s_m = make_features(_observe(rig, _moved(T, dof, -h))[0]).as_array()
        cols.append((s_p - s_m) / (2 * h))
    return np.stack(cols, 1)


def _row_errors(L, fd):
    """Per row: worst |L - fd| relative to the row's largest entry."""
    return np.max(np.abs(L - fd), 1) / np.max(np.abs(L), 1)


@pytest.mark.parametrize("view", range(len(VIEWS)))
def test_classical_interaction_matches_rendered_finite_differences(renders, view):
    rig = renders[view]
    mask, depth = _observe(rig, rig[3])
    assert mask.sum() > 1500, "the part must be well seen for a meaningful check"
    m = MomentFeatures.from_mask(mask, CAM)
    L = m.interaction(plane=plane_from_depth(mask, depth, CAM))
    fd = _finite_difference(rig, lambda mk: MomentFeatures.from_mask(mk, CAM))
    assert np.all(_row_errors(L, fd) < ROW_TOL), (L, fd)
    # flipping the sign of any one non-negligible entry must break the check (the test can fail)
    for i, j in zip(*np.nonzero(np.abs(L) > 0.25 * np.max(np.abs(L), 1, keepdims=True))):
        bad = L.copy()
        bad[i, j] = -bad[i, j]
        assert _row_errors(bad, fd)[i] > 2 * ROW_TOL, (i, j)


@pytest.mark.parametrize("view", range(len(VIEWS)))
def test_normalised_interaction_matches_rendered_finite_differences(renders, view):
    rig = renders[view]
    mask, depth = _observe(rig, rig[3])
    m = MomentFeatures.from_mask(mask, CAM)
    z_star, a_star = 1.5, m.area * 4.0

    def make(mk):
        return NormalisedMomentFeatures.from_moments(MomentFeatures.from_mask(mk, CAM), a_star, z_star)

    L = make(mask).interaction(plane=plane_from_depth(mask, depth, CAM))
    fd = _finite_difference(rig, make)
    assert np.all(_row_errors(L, fd) < ROW_TOL), (L, fd)


def test_simplified_variant_is_close_only_near_the_centre_and_literal_eq13_has_the_wrong_sign(renders):
    rig = renders[0]
    mask, depth = _observe(rig, rig[3])
    m = MomentFeatures.from_mask(mask, CAM)
    fd = _finite_difference(rig, lambda mk: MomentFeatures.from_mask(mk, CAM))
    Z = 1.0 / plane_from_depth(mask, depth, CAM)[2]
    simp = m.interaction(Z, variant="simplified")
    # translations agree; the centroid rows' rotational terms differ only by the 4 n_ij terms
    assert np.allclose(simp[:2, :3], fd[:2, :3], atol=0.02)
    assert np.all(np.abs(simp[:2] - fd[:2]).max(1) < 0.06)
    literal = m.interaction(Z, variant="paper_literal")
    assert np.sign(literal[2, 2]) != np.sign(fd[2, 2]) and np.sign(simp[2, 2]) == np.sign(fd[2, 2])


def test_features_of_a_synthetic_rectangle_are_exact():
    mask = np.zeros((480, 640), bool)
    mask[100:140, 400:480] = True  # 40 x 80 px, centre (439.5, 119.5)
    m = MomentFeatures.from_mask(mask, CAM)
    assert m.x_g == pytest.approx((439.5 - 320) / 320) and m.y_g == pytest.approx((119.5 - 240) / 320)
    assert m.area == pytest.approx(3200 / 320 ** 2)
    assert m.n20 == pytest.approx((80 / 320) ** 2 / 12) and m.n02 == pytest.approx((40 / 320) ** 2 / 12)
    assert m.n11 == pytest.approx(0.0, abs=1e-12)
    assert area_pct(mask) == pytest.approx(100 * 3200 / (640 * 480))
    assert area_to_pct(m.area, CAM) == pytest.approx(area_pct(mask))
    assert pct_to_area(area_to_pct(m.area, CAM), CAM) == pytest.approx(m.area)


def test_depth_from_area_inverts_the_projection():
    assert depth_from_area(0.5 / 2.0 ** 2, 0.5) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="must be > 0"):
        depth_from_area(0.0, 0.5)


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="empty mask"):
        MomentFeatures.from_mask(np.zeros((480, 640), bool), CAM)
    with pytest.raises(ValueError, match="differs from the camera"):
        MomentFeatures.from_mask(np.ones((10, 10), bool), CAM)
    m = MomentFeatures(0.0, 0.0, 0.01)
    with pytest.raises(ValueError, match="unknown variant 'nope'"):
        m.interaction(2.0, variant="nope")
    with pytest.raises(ValueError, match="need depth_m > 0"):
        m.interaction(-1.0)

