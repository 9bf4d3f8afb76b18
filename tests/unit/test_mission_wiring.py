"""The real control laws bound into the mission's Controllers (mission/wiring.py)."""

import numpy as np
import pytest

from config import CameraConfig
from control.geometry import PinholeCamera, Pose, rot_z
from control.pose_induction import TemplateModel
from control.types import PoseNed
from mission.controllers import optical_heading_rad
from mission.states import identify_side, side_route
from mission.plan import MaskTarget, load_mission
from mission.wiring import controllers_from_control

CAM_CFG = CameraConfig()
CAMERA = PinholeCamera.from_config(CAM_CFG)
TEMPLATE = TemplateModel.load()
T_WORLD_CAR = Pose(rot_z(np.pi), np.array([7.0, 0.5, 0.0]))  # facing the start at the origin


@pytest.fixture(scope="module")
def ctl():
    return controllers_from_control(CAMERA, CAM_CFG, TEMPLATE)


@pytest.fixture(scope="module")
def induction(ctl):
    points = {n: T_WORLD_CAR.apply(p) for n, p in TEMPLATE.keypoints.items()
              if n.startswith(("headlight", "wheel_lf", "wheel_rf", "mirror"))}
    return ctl.induce(points, method="similarity", rng=np.random.default_rng(0))


def fly(ctl, pose: PoseNed, goal: Pose, dt_s=0.05, steps=600) -> PoseNed:
    """Integrate the PBVS command kinematically (the body follows its velocity setpoint)."""
    for _ in range(steps):
        c = ctl.pbvs(ctl.camera_pose(pose), goal)
        p = pose.position_m + c.to_ned(pose.yaw_rad) * dt_s
        pose = PoseNed(*p, pose.yaw_rad + c.yaw_rate_rad_s * dt_s)
    return pose


def test_the_induction_places_the_template_where_the_car_is(induction):
    assert induction.scale == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(induction.T_world_template.t, T_WORLD_CAR.t, atol=1e-6)
    assert set(induction.vantage_T_world_cam) == {"front", "left", "right", "back"}


def test_the_start_faces_the_front_and_the_route_is_by_neighbours(ctl, induction):
    plan, _ = load_mission()
    start = identify_side(induction, ctl.camera_pose(PoseNed(0.0, 0.0, -2.5, 0.0)).t, plan.side_names)
    assert start == "front"
    assert side_route(plan, start) == ["front", "left", "back", "right"]


@pytest.mark.parametrize("side", ["front", "left", "right", "back"])
def test_pbvs_reaches_each_vantage_on_odometry(ctl, induction, side):
    goal = induction.vantage_T_world_cam[side]
    start = PoseNed(goal.t[0] + 1.0, goal.t[1] - 0.8, goal.t[2] + 0.3, optical_heading_rad(goal) + 0.4)
    end = ctl.camera_pose(fly(ctl, start, goal))
    assert np.linalg.norm(end.t - goal.t) < 0.02
    assert abs(np.angle(np.exp(1j * (optical_heading_rad(end) - optical_heading_rad(goal))))) < 0.01


@pytest.mark.parametrize("a, b", [("front", "left"), ("left", "back"), ("back", "right"),
                                  ("right", "front")])
def test_corner_waypoints_go_round_the_hull_facing_the_car(ctl, induction, a, b):
    v = induction.vantage_T_world_cam
    wps = ctl.corner_waypoints(induction, a, b, v[a], v[b], 2.0)
    assert len(wps) >= 1
    hull_car = T_WORLD_CAR.inverse().apply(induction.hull_world_m)
    for wp in wps:
        p = T_WORLD_CAR.inverse().apply(wp.t)
        assert np.any(np.abs(p[:2]) > np.abs(hull_car[:, :2]).max(axis=0) + 1.0)  # well outside
        to_car = induction.T_world_template.t - wp.t
        assert optical_heading_rad(wp) == pytest.approx(np.arctan2(to_car[1], to_car[0]), abs=0.05)


def test_image_servo_turns_and_closes_in_on_a_small_mask_right_of_centre(ctl):
    mask = np.zeros((CAMERA.height_px, CAMERA.width_px), bool)
    mask[220:260, 420:460] = True  # right of centre, ~0.5 % of the image
    cmd = ctl.image_servo(mask, MaskTarget(0.0, 0.0, 2.0), 3.0)
    assert cmd.yaw_rate_rad_s > 0 or cmd.right_m_s > 0  # toward the right
    assert cmd.forward_m_s > 0  # too small: closer


def test_keypoint_world_is_the_placed_template(ctl, induction):
    p = ctl.keypoint_world(induction, "wheel_lb")
    assert np.allclose(p, T_WORLD_CAR.apply(TEMPLATE.keypoints["wheel_lb"]), atol=1e-6)
    assert ctl.keypoint_world(induction, "no_such_keypoint") is None
