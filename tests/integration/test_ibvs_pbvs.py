"""IBVS and PBVS over the drone's 4 DOF: the body-to-camera map, convergence in closed loop, saturation.

The closed loop is kinematic: a planar part (a disc, like a wheel's face) is rasterised by the
pinhole camera into a mask, the features come from that mask, and the commanded body velocity
moves the drone for one period.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z, so3_log
from control.ibvs import (AdaptiveGain, J_cam_body4, Limits4, adaptive_gain, ibvs_velocity, part_features,
                          saturate, servo_command)
from control.moments import MomentFeatures, NormalisedMomentFeatures, depth_from_area, pct_to_area
from control.pbvs import PbvsGains, converged, ellipse_angle, ellipse_point, ellipse_waypoints, pbvs_velocity
from control.types import PoseNed, VelocityBodyFrd

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)
TILT_RAD, MOUNT_M = np.radians(10.0), (0.12, 0.0, 0.03)
J = J_cam_body4(TILT_RAD, MOUNT_M)
DT_S = 0.05
RADIUS_M = 0.33  # the part: a vertical disc at the origin facing north (-x), like a wheel seen from the side
DISC_WORLD = np.array([[0.0, RADIUS_M * np.cos(t), RADIUS_M * np.sin(t)]
                       for t in np.linspace(0, 2 * np.pi, 96, endpoint=False)])
PART_AREA_M2 = np.pi * RADIUS_M ** 2
AREA_STAR = pct_to_area(10.0, CAM)  # wheels: 10 % of the image
Z_STAR_M = depth_from_area(AREA_STAR, PART_AREA_M2)


def _cam(body: PoseNed) -> Pose:
    return T_world_cam(body.as_pose(), TILT_RAD, MOUNT_M)


def _mask(body: PoseNed) -> np.ndarray:
    T_c_w = _cam(body).inverse()
    uv, front = CAM.project(T_c_w.apply(DISC_WORLD))
    mask = np.zeros((CAM.height_px, CAM.width_px), np.uint8)
    if front.all():
        cv2.fillPoly(mask, [np.round(uv * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _depth(body: PoseNed) -> float:
    return float(_cam(body).inverse().apply(np.zeros(3))[2])


def _move(body: PoseNed, cmd: VelocityBodyFrd, dt_s: float = DT_S) -> PoseNed:
    p = body.position_m + cmd.to_ned(body.yaw_rad) * dt_s
    return PoseNed(*p, body.yaw_rad + cmd.yaw_rate_rad_s * dt_s)


def _start(x_g: float, y_g: float, area_factor: float, yaw_off_rad: float = 0.0) -> PoseNed:
    """A body pose that sees the disc at centroid ~(x_g, y_g) with area ~ AREA_STAR / area_factor."""
    z = Z_STAR_M * np.sqrt(area_factor)
    R_wc = _cam(PoseNed(0, 0, 0, yaw_off_rad)).R
    p_cam = -(R_wc @ np.array([x_g * z, y_g * z, z]))  # the camera sees the origin at (x_g, y_g)
    c0 = _cam(PoseNed(0, 0, 0, yaw_off_rad)).t
    return PoseNed(*(p_cam - c0), yaw_off_rad)


def _servo(body, features_of, desired, depth_scale, variant="classical", steps=400,
           gain=AdaptiveGain(1.2, 0.4, 8.0)):
    """Run the loop; returns (final body, steps taken to converge or None)."""
    for k in range(steps):
        mask = _mask(body)
        if not mask.any():
            return body, None
        m = MomentFeatures.from_mask(mask, CAM)
        if abs(m.area - AREA_STAR) <= 0.05 * AREA_STAR and max(abs(m.x_g), abs(m.y_g)) <= 0.02:
            return body, k
        f = features_of(m)
        depth = _depth(body) * depth_scale if isinstance(f, MomentFeatures) else None
        cmd = servo_command(f, desired, depth, J, gain, variant=variant, limits=Limits4(1.0, 0.6))
        body = _move(body, cmd)
    return body, None


CENTROID_AREA = (lambda m: m, np.array([0.0, 0.0, AREA_STAR]))


def _normalised(z_star_scale):
    z = Z_STAR_M * z_star_scale
    return (lambda m: NormalisedMomentFeatures.from_moments(m, AREA_STAR, z), np.array([0.0, 0.0, z]))


@pytest.mark.parametrize("depth_scale", [0.7, 1.0, 1.3])
@pytest.mark.parametrize("kind", ["classical", "simplified", "normalised"])
@pytest.mark.parametrize("start", [(0.3, 0.225, 3.0, 0.0), (-0.3, -0.2, 3.0, 0.25)])
def test_part_ibvs_converges_with_depth_error(kind, depth_scale, start):
    body = _start(*start)
    m0 = MomentFeatures.from_mask(_mask(body), CAM)
    assert m0.area == pytest.approx(AREA_STAR / start[2], rel=0.1) and abs(m0.x_g - start[0]) < 0.03
    if kind == "normalised":
        features_of, desired = _normalised(depth_scale)
        final, k = _servo(body, features_of, desired, 1.0)
    else:
        final, k = _servo(body, *CENTROID_AREA, depth_scale, variant=kind)
    assert k is not None, f"did not converge: {MomentFeatures.from_mask(_mask(final), CAM)}"


def test_literal_eq13_area_row_drives_the_area_away():
    body = _start(0.0, 0.0, 3.0)
    final, k = _servo(body, *CENTROID_AREA, 1.0, variant="paper_literal", steps=60)
    assert k is None
    assert MomentFeatures.from_mask(_mask(final), CAM).area < AREA_STAR / 3.0


@pytest.mark.parametrize("dof", range(4))
def test_J_cam_body4_matches_the_camera_motion_of_the_body(dof):
    body = PoseNed(1.0, -2.0, -1.5, 0.7)
    u = np.zeros(4)
    u[dof] = 1.0
    h = 1e-5
    T0 = _cam(body)
    T1 = _cam(_move(body, VelocityBodyFrd.from_array(u), h))
    d = T0.inverse() @ T1
    twist_cam = np.concatenate([d.t, so3_log(d.R)]) / h
    assert np.allclose(twist_cam, J[:, dof], atol=1e-4)


def test_ibvs_velocity_is_the_pseudo_inverse_law():
    rng = np.random.default_rng(3)
    L, e = rng.normal(size=(3, 4)), rng.normal(size=3)
    v = ibvs_velocity(L, e, 0.5)
    assert np.allclose(L @ v, -0.5 * e)  # a full-row-rank L: the error decays exactly at rate lambda
    with pytest.raises(ValueError, match="3 rows but the error has 2"):
        ibvs_velocity(L, e[:2], 0.5)


def test_adaptive_gain_schedule():
    g = AdaptiveGain(2.0, 0.5, 6.0)
    assert g(np.zeros(3)) == pytest.approx(2.0)
    assert g(np.array([0.0, -100.0, 0.0])) == pytest.approx(0.5)
    h = 1e-6
    assert (adaptive_gain(h, 2.0, 0.5, 6.0) - 2.0) / h == pytest.approx(-6.0, rel=1e-3)  # slope at 0
    with pytest.raises(ValueError, match="gain_at_zero >= gain_at_infinity"):
        AdaptiveGain(0.1, 0.5, 1.0)


def test_saturation_keeps_direction():
    v = np.array([3.0, -4.0, 0.0, 0.2])
    s = saturate(v, Limits4(1.0, 1.0))
    assert np.linalg.norm(s[:3]) == pytest.approx(1.0)
    assert np.allclose(s / np.linalg.norm(s), v / np.linalg.norm(v))
    s = saturate(np.array([0.1, 0.0, 0.0, 2.0]), Limits4(1.0, 0.5))
    assert s[3] == pytest.approx(0.5) and s[0] == pytest.approx(0.025)
    assert np.allclose(saturate(np.array([0.1, 0.1, 0.0, 0.1]), Limits4()), [0.1, 0.1, 0.0, 0.1])


@pytest.mark.parametrize("goal", [PoseNed(4.0, -3.0, -2.5, 1.2), PoseNed(-2.0, 5.0, -1.0, -2.8)])
def test_pbvs_reaches_a_pose(goal):
    body = PoseNed(0.0, 0.0, -1.5, 0.3)
    limits = Limits4(1.0, 0.6)
    T_goal = _cam(goal)
    for _ in range(600):
        if converged(_cam(body), T_goal, 0.02, 0.01):
            break
        cmd = pbvs_velocity(_cam(body), T_goal, PbvsGains(0.8, 0.8), limits, J)
        assert cmd.speed_m_s <= limits.max_speed_m_s + 1e-9
        assert abs(cmd.yaw_rate_rad_s) <= limits.max_yaw_rate_rad_s + 1e-9
        body = _move(body, cmd)
    assert converged(_cam(body), T_goal, 0.02, 0.01)
    assert np.allclose(body.position_m, goal.position_m, atol=0.03)


def test_pbvs_needs_the_mount_map():
    with pytest.raises(ValueError, match="J"):
        pbvs_velocity(Pose.identity(), Pose.identity())


def test_ellipse_waypoints_go_the_short_way_and_never_across():
    center, axes, yaw = (10.0, 5.0, -2.0), (4.0, 3.0), 0.5
    wps = ellipse_waypoints(center, axes, yaw, 0.0, np.pi / 2, step=np.pi / 8)
    assert len(wps) == 5
    first, last = wps[0], wps[-1]
    assert np.allclose(first.position_m, np.array(center) + rot_z(yaw) @ [4.0, 0, 0])
    assert np.allclose(last.position_m, np.array(center) + rot_z(yaw) @ [0, 3.0, 0])
    for w in wps:  # on the ellipse, at the centre's height, facing the centre
        q = rot_z(yaw).T @ (w.position_m - center)
        assert (q[0] / 4.0) ** 2 + (q[1] / 3.0) ** 2 == pytest.approx(1.0) and q[2] == pytest.approx(0.0)
        to_c = np.array(center[:2]) - w.position_m[:2]
        assert np.arctan2(to_c[1], to_c[0]) == pytest.approx(w.yaw_rad)
    back = ellipse_waypoints(center, axes, yaw, np.pi * 0.9, -np.pi * 0.9, step=0.1)  # across +-pi
    assert len(back) == 8 and all(abs(abs(ellipse_angle(w.position_m, center, axes, yaw)) - np.pi) < 0.35 for w in back)
    with pytest.raises(ValueError, match="adjacent sides only"):
        ellipse_waypoints(center, axes, yaw, 0.0, np.pi)
    assert ellipse_point(center, axes, yaw, 0.0).yaw_rad == pytest.approx(yaw + np.pi - 2 * np.pi)
    for t in (-2.5, -0.4, 0.0, 1.1, 3.0):  # ellipse_angle inverts ellipse_point, even far off the ellipse
        p = ellipse_point(center, axes, yaw, t).position_m
        assert ellipse_angle(p, center, axes, yaw) == pytest.approx(t)
        assert ellipse_angle(center + 3.0 * (p - np.asarray(center)), center, axes, yaw) == pytest.approx(t)



@pytest.mark.parametrize("car_name, part, depth_scale", [("template", "wheel_rf", 1.3), ("suv_a", "wheel_rb", 0.7)])
def test_part_ibvs_converges_on_rendered_labels(car_name, part, depth_scale):
    """The whole loop on real renders: label mask -> moments -> 4-DOF command -> kinematic drone."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from config import WorldConfig
    from sitl.cars.car import build_car, load_car
    from config.category import car_category
    from sitl.render.render import SceneRenderer
    from sitl.render.scene import build_scene

    car = build_car(load_car(car_name))
    scene = build_scene(car, (0.0, 0.0, 0.0), WorldConfig(), CAM, clutter=False)
    iid, kp = car_category().instance_id(part), car.keypoints_car_m[part]
    radius_m = car.spec.wheel_radius_m
    area_star = pct_to_area(10.0, CAM)
    body = PoseNed(kp[0] + 0.5, kp[1] + 2.6, kp[2] - 0.6, -np.pi / 2 + 0.15)  # off-centre, too far
    with SceneRenderer(scene) as r:
        data = scene.make_data()
        for k in range(300):
            mask = r.render(data, _cam(body), what=("labels",)).labels == iid
            m = MomentFeatures.from_mask(mask, CAM)
            if k == 0:  # a real offset to start from: too small, off-centre
                assert m.area < 0.6 * area_star and abs(m.x_g) > 0.1, m
            if abs(m.area - area_star) <= 0.05 * area_star and max(abs(m.x_g), abs(m.y_g)) <= 0.02:
                break
            depth = depth_from_area(m.area, np.pi * radius_m ** 2) * depth_scale  # depth from the part's size
            body = _move(body, servo_command(m, [0.0, 0.0, area_star], depth, J, 0.8, limits=Limits4(1.0, 0.6)))
    assert k > 10 and abs(m.area - area_star) <= 0.05 * area_star and max(abs(m.x_g), abs(m.y_g)) <= 0.02, m


def test_part_features_builds_both_sets():
    mask = _mask(_start(0.2, 0.1, 2.0))
    f, d = part_features(mask, CAM, AREA_STAR)
    assert isinstance(f, MomentFeatures) and np.allclose(d, [0, 0, AREA_STAR])
    f, d = part_features(mask, CAM, AREA_STAR, Z_STAR_M, kind="normalised")
    assert f.a_n == pytest.approx(Z_STAR_M * np.sqrt(2.0), rel=0.05) and np.allclose(d, [0, 0, Z_STAR_M])
    with pytest.raises(ValueError, match="needs desired_depth_m"):
        part_features(mask, CAM, AREA_STAR, kind="normalised")
    with pytest.raises(ValueError, match="unknown kind 'x'"):
        part_features(mask, CAM, AREA_STAR, kind="x")


def measure_feature_sets(n_starts: int = 40, seed: int = 0, gain=0.8) -> None:
    """The measurement behind ``control.ibvs.DEFAULT_FEATURES``: convergence over random starts.

    Run: ``python tests/integration/test_ibvs_pbvs.py``. Starts: centroid up to 0.45 / 0.35 (normalised) off,
    area 1.5-5x too small, yaw -0.3..0.3 rad; depth (or Z*) wrong by -30 % and +30 %.
    """
    rng = np.random.default_rng(seed)
    starts = [(rng.uniform(-0.45, 0.45), rng.uniform(-0.35, 0.35), rng.uniform(1.5, 5.0), rng.uniform(-0.3, 0.3))
              for _ in range(n_starts)]
    for kind in ("classical", "simplified", "normalised"):
        for scale in (0.7, 1.3):
            if kind == "normalised":
                runs = [_servo(_start(*s), *_normalised(scale), 1.0, gain=gain)[1] for s in starts]
            else:
                runs = [_servo(_start(*s), *CENTROID_AREA, scale, variant=kind, gain=gain)[1] for s in starts]
            ok = [k for k in runs if k is not None]
            t = f"median {np.median(ok) * DT_S:.2f} s, max {max(ok) * DT_S:.2f} s" if ok else "-"
            print(f"{kind:10s} depth x{scale}: {len(ok)}/{len(runs)} converged, {t}")


if __name__ == "__main__":
    measure_feature_sets()
