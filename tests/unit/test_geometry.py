"""Property tests of the frame conventions and the camera model (seeded, round trips)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import CameraConfig, ConfigError
from control.geometry import (R_FRD_OPTICAL, PinholeCamera, Pose, R_body_cam, R_to_euler, R_to_quat,
                              T_world_cam, enu_to_ned, euler_to_R, ned_to_enu, pose_enu_to_ned,
                              pose_ned_to_enu, quat_to_R, so3_exp, so3_log, twist_transform, wrap_angle)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
coord = st.floats(-50, 50, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
rotvec = st.tuples(angle, angle, angle).map(lambda v: np.array(v) * 0.999)


def pose_from(w, t):
    return Pose(so3_exp(w), t)


@settings(max_examples=60, deadline=None)
@given(rotvec, vec3, rotvec, vec3, vec3)
def test_compose_inverse_and_apply(w1, t1, w2, t2, p):
    A, B = pose_from(w1, t1), pose_from(w2, t2)
    assert np.allclose((A @ A.inverse()).as_matrix(), np.eye(4), atol=1e-9)
    assert np.allclose((A @ B).apply(p), A.apply(B.apply(p)), atol=1e-8)
    assert np.allclose((A @ B).inverse().as_matrix(), (B.inverse() @ A.inverse()).as_matrix(), atol=1e-9)
    assert np.allclose(A.as_matrix() @ np.append(p, 1), np.append(A @ p, 1), atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(rotvec)
def test_exp_log_quaternion_round_trips(w):
    R = so3_exp(w)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-8)
    assert np.allclose(quat_to_R(R_to_quat(R)), R, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_euler_round_trip(roll, pitch, yaw):
    r, p, y = R_to_euler(euler_to_R(roll, pitch, yaw))
    assert np.allclose(wrap_angle(np.array([r - roll, p - pitch, y - yaw])), 0, atol=1e-9)


def test_conventions_by_hand():
    # yaw +90 deg: body forward points east in NED.
    assert np.allclose(euler_to_R(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # positive pitch raises the nose (forward gains an up, i.e. negative-down, component)
    assert (euler_to_R(0, 0.3, 0) @ [1, 0, 0])[2] < 0
    # NED north/east/down -> ENU north is y, east is x, up is -down
    assert np.allclose(ned_to_enu([1, 2, 3]), [2, 1, -3])
    assert np.allclose(enu_to_ned(ned_to_enu([1, 2, 3])), [1, 2, 3])
    # optical z looks forward, x right, y down
    assert np.allclose(R_FRD_OPTICAL @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(R_FRD_OPTICAL @ [1, 0, 0], [0, 1, 0])
    # tilting down makes the optical axis point below the horizon (positive down in FRD)
    assert (R_body_cam(np.radians(20)) @ [0, 0, 1])[2] > 0


@settings(max_examples=40, deadline=None)
@given(rotvec, vec3)
def test_ned_enu_pose_round_trip(w, t):
    T = pose_from(w, t)
    back = pose_enu_to_ned(pose_ned_to_enu(T))
    assert np.allclose(back.as_matrix(), T.as_matrix(), atol=1e-9)
    # the same physical point, in both worlds
    p_b = np.array([0.3, -0.2, 0.5])
    assert np.allclose(ned_to_enu(T @ p_b), pose_ned_to_enu(T) @ (np.diag([1, -1, -1]) @ p_b))


def test_stabilised_camera_ignores_roll_and_pitch():
    level = Pose(euler_to_R(0, 0, 0.7), [1, 2, -3])
    tilted = Pose(euler_to_R(0.2, -0.15, 0.7), [1, 2, -3])
    a = T_world_cam(level, 0.2, (0.1, 0, 0.05), stabilised=True)
    b = T_world_cam(tilted, 0.2, (0.1, 0, 0.05), stabilised=True)
    assert np.allclose(a.as_matrix(), b.as_matrix())
    c = T_world_cam(tilted, 0.2, (0.1, 0, 0.05), stabilised=False)
    assert not np.allclose(a.R, c.R)


@settings(max_examples=40, deadline=None)
@given(rotvec, vec3, vec3, vec3)
def test_twist_transform_matches_rigid_motion(w, t, v_b, om_b):
    """Velocity of a point moving with a rigid body, computed in frame a and in frame b."""
    T_a_b = pose_from(w, t)
    V = twist_transform(T_a_b)
    va, wa = np.split(V @ np.concatenate([v_b, om_b]), 2)
    # the origin of b moves at v_b (in b); the origin of a, rigidly attached, moves at
    # v_b + om_b x p where p = position of a's origin in b.
    p_a_origin_in_b = T_a_b.inverse().t
    v_origin_a_in_b = v_b + np.cross(om_b, p_a_origin_in_b)
    assert np.allclose(va, T_a_b.R @ v_origin_a_in_b, atol=1e-6)
    assert np.allclose(wa, T_a_b.R @ om_b, atol=1e-9)


cams = st.builds(PinholeCamera.from_intrinsics, st.floats(100, 900), st.floats(100, 900),
                 st.floats(100, 500), st.floats(80, 400), st.just(640), st.just(480))


@settings(max_examples=60, deadline=None)
@given(cams, st.floats(-300, 900), st.floats(-300, 700), st.floats(0.1, 80))
def test_project_backproject_round_trip(cam, u, v, z):
    p = cam.backproject([[u, v]], z)
    uv, front = cam.project(p)
    assert front.all() and np.allclose(uv, [[u, v]], atol=1e-6)
    assert np.isclose(p[0, 2], z)


def test_points_behind_the_camera_are_flagged():
    cam = PinholeCamera.from_config(CameraConfig())
    uv, front = cam.project([[0, 0, -1.0], [0, 0, 2.0]])
    assert front.tolist() == [False, True] and np.allclose(uv[1], [320, 240])
    assert cam.in_image(uv[1]) and not cam.in_image(np.array([700.0, 10.0]))
    assert np.isclose(np.degrees(cam.hfov_rad), 90.0)


OPENCV_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 410.5, 0., 318.2, 0., 411.0, 241.7, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.28, 0.07, 0.001, -0.0005, 0. ]
"""

ROS_YAML = """image_width: 640
image_height: 480
camera_name: front
camera_matrix: {rows: 3, cols: 3, data: [410.5, 0, 318.2, 0, 411.0, 241.7, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.28, 0.07, 0.001, -0.0005, 0]}
"""


@pytest.mark.parametrize("text", [OPENCV_YAML, ROS_YAML], ids=["opencv", "ros"])
def test_calibration_files(tmp_path, text):
    path = tmp_path / "calib.yaml"
    path.write_text(text)
    cam = PinholeCamera.from_opencv_yaml(path)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (410.5, 411.0, 318.2, 241.7)
    assert cam.width_px == 640 and np.allclose(cam.distortion, [-0.28, 0.07, 0.001, -0.0005, 0])
    cfg_cam = PinholeCamera.from_config(CameraConfig(calibration_file=str(path)))
    assert cfg_cam.fx == 410.5


def test_calibration_errors_name_file_and_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("image_width: 640\nimage_height: 480\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: camera_matrix: missing"):
        PinholeCamera.from_opencv_yaml(path)
    with pytest.raises(ConfigError, match="not found"):
        PinholeCamera.from_opencv_yaml(tmp_path / "none.yaml")
