"""mission/keypoint_guide.py: Part-IBVS follows the part's keypoint until its mask appears."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from config.category import load_category
from control.types import VelocityBodyFrd
from mission.keypoint_guide import KeypointGuide
from mission.plan import KeypointGuideConfig, load_mission
from perception.types import Detections
from mission_bench import CAMERA, Bench, Doubles, camera_pose

CAT = load_category()
ON = KeypointGuideConfig(enabled=True, min_conf=0.5, standoff_m=1.2, standoff_tol_m=0.1)


def detections(uv=(100.0, 60.0), conf=0.9, part="mirror_l", size=(160, 120)) -> Detections:
    k = len(CAT.keypoints)
    kp, kc = np.full((k, 2), np.nan), np.zeros(k)
    i = CAT.keypoint_id(CAT.keypoint_of_instance(part))
    kp[i], kc[i] = uv, conf
    return Detections(1, 0.0, size, np.zeros(size[::-1], np.uint8), kp, kc)


def test_the_disc_is_centred_on_the_keypoint_and_grows_as_the_part_nears_the_standoff():
    g = KeypointGuide(CAT, "mirror_l", ON)
    areas = []
    for z_m in (4.8, 2.4):
        disc = g.mask(detections(), z_m, area_pct=1.0)
        v, u = np.nonzero(disc)
        assert abs(u.mean() - 100.0) < 0.5 and abs(v.mean() - 60.0) < 0.5
        areas.append(disc.sum())
    expected = [1.0 / 100 * 160 * 120 * (1.2 / z) ** 2 for z in (4.8, 2.4)]
    assert areas[0] == pytest.approx(expected[0], rel=0.35) and areas[1] == pytest.approx(expected[1], rel=0.1)
    assert areas[1] > 3 * areas[0]


@pytest.mark.parametrize("why, det, z_m, cfg", [
    ("within the standoff", detections(), 1.25, ON),
    ("keypoint not confident", detections(conf=0.3), 3.0, ON),
    ("keypoint outside the image", detections(uv=(170.0, 60.0)), 3.0, ON),
    ("keypoint not found", detections(uv=(np.nan, np.nan)), 3.0, ON),
    ("guide off", detections(), 3.0, KeypointGuideConfig(enabled=False)),
])
def test_no_guide(why, det, z_m, cfg):
    assert KeypointGuide(CAT, "mirror_l", cfg).mask(det, z_m, 1.0) is None, why


def test_a_part_without_a_keypoint_has_no_guide():
    assert KeypointGuide(CAT, "body", ON).mask(detections(), 3.0, 1.0) is None


def test_a_mask_far_from_its_confident_keypoint_disagrees():
    g = KeypointGuide(CAT, "mirror_l", dataclasses.replace(ON, max_keypoint_offset=1.0))
    mask = np.zeros((120, 160), bool)
    mask[50:70, 70:90] = True  # centroid (79.5, 59.5), equivalent radius 11.3 px
    assert not g.keypoint_disagrees(detections(uv=(82.0, 62.0)), mask)
    assert not g.keypoint_disagrees(detections(uv=(89.5, 59.5)), mask)  # 10 px: inside the radius
    assert g.keypoint_disagrees(detections(uv=(105.0, 59.5)), mask)  # 25.5 px: a fragment's centroid
    assert not g.keypoint_disagrees(detections(uv=(105.0, 59.5), conf=0.3), mask)  # unsure keypoint: no say
    assert not g.keypoint_disagrees(detections(uv=(np.nan, np.nan)), mask)
    assert not KeypointGuide(CAT, "mirror_l", ON).keypoint_disagrees(detections(uv=(105.0, 59.5)), mask)  # off


def test_the_reconstruction_decides_between_a_far_keypoint_and_the_mask():
    """A keypoint beside the mask overrules it only when the part's projected 3D estimate sides with
    the keypoint (a fragment of the part), not when it sides with the mask (the network erring)."""
    g = KeypointGuide(CAT, "mirror_l", dataclasses.replace(ON, max_keypoint_offset=1.0))
    mask = np.zeros((120, 160), bool)
    mask[50:70, 70:90] = True  # centroid (79.5, 59.5), equivalent radius 11.3 px
    far = detections(uv=(105.0, 59.5))
    assert g.keypoint_disagrees(far, mask, expected_uv=(100.0, 60.0))  # the estimate at the keypoint: a fragment
    assert not g.keypoint_disagrees(far, mask, expected_uv=(82.0, 58.0))  # the estimate on the mask: the network errs
    assert g.keypoint_disagrees(far, mask, expected_uv=(np.nan, np.nan))  # no estimate: the keypoint alone
    assert not g.keypoint_disagrees(detections(uv=(82.0, 62.0)), mask, expected_uv=(150.0, 10.0))  # agree: no veto


def test_part_ibvs_does_not_capture_on_a_mask_its_keypoint_contradicts():
    b = Bench(part_guide=dict(enabled=True, max_keypoint_offset=1.0))
    b.run_to_state("PART_IBVS")
    part = b.mission.part
    b.keypoint_uv = (5.0, 5.0)  # far from the centred mask of the part, where the reconstruction puts it
    b.mission.car.part_point_world = lambda part: b.mission.ctl.camera_pose(b.pose).apply(
        CAMERA.backproject((5.0, 5.0), 1.0)[0])
    for _ in range(int(3.0 / b.dt_s)):
        assert b.tick().state == "PART_IBVS"
    assert [e.part for e in b.events("capture_vetoed")] == [part]
    b.keypoint_uv = (CAMERA.width_px / 2, CAMERA.height_px / 2)  # the keypoint on the mask: it captures
    assert b.run_to_state("CAPTURE", max_s=5.0).part == part


def test_part_ibvs_captures_a_mask_the_reconstruction_backs_against_its_keypoint():
    b = Bench(part_guide=dict(enabled=True, max_keypoint_offset=1.0))
    b.run_to_state("PART_IBVS")
    part = b.mission.part
    b.keypoint_uv = (5.0, 5.0)  # the network's keypoint far from the centred mask ...
    centre = (CAMERA.width_px / 2, CAMERA.height_px / 2)  # ... which is where the reconstruction puts the part
    b.mission.car.part_point_world = lambda part: b.mission.ctl.camera_pose(b.pose).apply(
        CAMERA.backproject(centre, 1.0)[0])
    assert b.run_to_state("CAPTURE", max_s=5.0).part == part
    assert b.events("capture_vetoed") == []


class Approaching(Doubles):
    """Image servoing that flies forward at 0.5 m/s (the bench's default barely moves)."""

    def image_servo(self, mask, target, depth_m) -> VelocityBodyFrd:
        self.servo_calls.append((target, depth_m))
        return VelocityBodyFrd(0.5, 0.0, 0.0, 0.0)


def bench_without_the_part_mask(**guide) -> tuple[Bench, str]:
    b = Bench(doubles=Approaching(), part_guide=dict(enabled=True, **guide))
    b.run_to_state("PART_IBVS")
    b.part_area_pct = 0.0  # the mask is gone; the part's keypoint (confidence 1 on the bench) stays
    return b, b.mission.part


def depth_m(b: Bench, part: str) -> float:
    return b.mission.car.part_depth_m(part, camera_pose(b.pose))


def test_without_its_mask_the_part_is_approached_by_its_keypoint_and_never_captured():
    b, part = bench_without_the_part_mask(standoff_m=1.2)
    z0 = depth_m(b, part)
    for _ in range(int(2 * b.cfg.perception_lost.lost_after_s / b.dt_s)):  # past the lost timer
        out = b.tick()
        assert out.state == "PART_IBVS"
    assert b.events("keypoint_guide")[0].data["active"] is True
    assert out.command.forward_m_s > 0 and depth_m(b, part) < z0 - 0.5
    b.part_area_pct = None  # the mask appears: it takes over and captures
    assert b.run_to_state("CAPTURE", max_s=10.0).part == part
    assert b.events("keypoint_guide")[-1].data["active"] is False


def test_at_the_standoff_without_a_mask_the_part_is_lost_as_before():
    b, part = bench_without_the_part_mask(standoff_m=1.2)
    stop_m = depth_m(b, part) - 1.0
    b.mission.cfg = dataclasses.replace(b.cfg, part_guide=dataclasses.replace(b.cfg.part_guide, standoff_m=stop_m))
    out = b.run_to_state("PERCEPTION_LOST", max_s=20.0)
    assert out.part == part and depth_m(b, part) <= stop_m + b.cfg.part_guide.standoff_tol_m + 0.1
    assert "CAPTURE" not in b.states()


# --- the depth floor of Part-IBVS (control/servo_task.py DepthFloor) -------------------------

def floor_cfg(min_depth_m=0.35, gain=0.6):
    from mission.plan import ImageServoConfig
    return ImageServoConfig(min_depth_m=min_depth_m, approach_gain_per_s=gain)


def depth_floored(cmd, T, yaw_rad, depth_m, c):
    """The Part-IBVS depth floor of config ``c`` on ``cmd``, the target ``depth_m`` ahead."""
    from control.servo_task import DepthFloor, ServoContext
    return DepthFloor(c.min_depth_m, c.approach_gain_per_s).apply(cmd, ServoContext(T, yaw_rad, 0.0, 1.0, depth_m,
                                                                                    depth_m))


def test_at_the_floor_the_approach_goes_and_the_centring_stays():
    from control.types import PoseNed
    pose = PoseNed(0.0, 0.0, -1.0, 0.3)
    T = camera_pose(pose)
    cmd = VelocityBodyFrd(0.4, 0.1, 0.05, 0.02)
    out = depth_floored(cmd, T, pose.yaw_rad, 0.35, floor_cfg())
    axis = T.R[:, 2]
    assert abs(out.to_ned(pose.yaw_rad) @ axis) < 1e-9
    lateral = cmd.to_ned(pose.yaw_rad) - (cmd.to_ned(pose.yaw_rad) @ axis) * axis
    assert np.allclose(out.to_ned(pose.yaw_rad), lateral) and out.yaw_rate_rad_s == cmd.yaw_rate_rad_s
    half = depth_floored(cmd, T, pose.yaw_rad, 0.45, floor_cfg())  # 0.1 m left: at most 0.1 m/s toward it
    assert half.to_ned(pose.yaw_rad) @ axis == pytest.approx(0.1)


def test_moving_away_or_far_or_without_a_floor_is_untouched():
    from control.types import PoseNed
    pose = PoseNed(0.0, 0.0, -1.0, 0.0)
    T = camera_pose(pose)
    back = VelocityBodyFrd(-0.3, 0.0, 0.0, 0.0)
    assert depth_floored(back, T, 0.0, 0.2, floor_cfg()) == back
    fwd = VelocityBodyFrd(0.3, 0.0, 0.0, 0.0)
    assert depth_floored(fwd, T, 0.0, 2.0, floor_cfg()) == fwd
    assert depth_floored(fwd, T, 0.0, 0.2, floor_cfg(min_depth_m=0.0)) == fwd


def test_part_ibvs_chasing_a_mask_that_stays_too_small_stops_at_the_floor():
    # parts without their own floor (the shipped headlights and mirrors have one) stop at part_ibvs's
    b = Bench(plan=plan_with_floors(None), doubles=Approaching(), part_ibvs=dict(min_depth_m=3.0))
    approach_stops_at_the_floor(b, 3.0)


def plan_with_floors(min_depth_m):
    """The shipped plan with every part's own depth floor set to ``min_depth_m`` (None: none)."""
    plan, _ = load_mission()
    sides = tuple(dataclasses.replace(s, parts=tuple(dataclasses.replace(p, min_depth_m=min_depth_m) for p in s.parts))
                  for s in plan.sides)
    return dataclasses.replace(plan, sides=sides)


def approach_stops_at_the_floor(b: Bench, floor_m: float) -> None:
    """In Part-IBVS on a mask far below A* (the servo keeps asking to approach), the part's depth
    never goes under ``floor_m`` and does come close to it."""
    b.run_to_state("PART_IBVS")
    part = b.mission.part
    b.part_area_pct = 0.2
    assert depth_m(b, part) > floor_m + 0.5
    for _ in range(int(15.0 / b.dt_s)):
        if b.tick().state != "PART_IBVS":
            break
        assert depth_m(b, part) > floor_m - 0.05
    assert depth_m(b, part) < floor_m + 0.2  # it did close in, up to the floor


def test_a_part_of_the_plan_with_its_own_floor_stops_there():
    b = Bench(plan=plan_with_floors(3.0), doubles=Approaching(), part_ibvs=dict(min_depth_m=0.35))
    approach_stops_at_the_floor(b, 3.0)


def part_ibvs_with_template_ahead(tri_depth_m: float, ahead_m: float):
    """Part-IBVS (floor 0.35 m) on a centred mask at 0.7 A*, the part triangulated ``tri_depth_m`` down
    the optical axis and its placed-template keypoint ``ahead_m`` nearer; (bench, part, axis)."""
    b = Bench(plan=plan_with_floors(None), doubles=Approaching(), part_ibvs=dict(min_depth_m=0.35))
    b.run_to_state("PART_IBVS")
    part, T = b.mission.part, camera_pose(b.pose)
    kp, axis = b.plan.category.keypoint_of_instance(part), T.R[:, 2]
    b.mission.car.points_world[kp] = T.t + tri_depth_m * axis
    template = T.t + (tri_depth_m - ahead_m) * axis
    ctl = dataclasses.replace(b.mission.ctl, keypoint_world=lambda induction, name: template if name == kp else None)
    b.mission.ctl = b.mission.car.ctl = ctl
    b.part_area_pct = 0.7 * next(p.area_pct for s in b.plan.sides for p in s.parts if p.name == part)
    return b, part, axis


def toward_part_m_s(b: Bench, axis) -> float:
    yaw = b.pose.yaw_rad
    return float(b.tick().command.to_ned(yaw) @ axis)


def test_a_template_keypoint_far_in_front_of_the_triangulated_one_does_not_stop_the_approach():
    # A tall short-hood city car: the template's headlight stands 0.7 m in front of the triangulated one.
    # Taken as it is, it puts the floor's depth at 0.3 m while the part is 0.93 m away, and the drone
    # hovers, centred, at 0.7 A* until the 40 s timeout. So the template pulls the floor at most
    # RANSAC_THRESHOLD_M (0.3 m) nearer: 0.63 m, and the servo's capped 0.1 m/s approach goes through.
    from control.alignment import RANSAC_THRESHOLD_M

    b, part, axis = part_ibvs_with_template_ahead(0.93, 0.70)
    T = camera_pose(b.pose)
    assert b.mission.car.part_nearest_depth_m(part, T) == pytest.approx(0.93 - RANSAC_THRESHOLD_M)
    assert toward_part_m_s(b, axis) > 0.09


def test_a_template_keypoint_a_little_in_front_still_holds_the_floor():
    # within the outlier distance the nearer keypoint (the template's) is the floor's, as before: a
    # keypoint triangulated with little parallax can sit decimetres behind the part
    b, part, axis = part_ibvs_with_template_ahead(0.60, 0.20)
    assert b.mission.car.part_nearest_depth_m(part, camera_pose(b.pose)) == pytest.approx(0.40)
    assert toward_part_m_s(b, axis) == pytest.approx(1.0 * (0.40 - 0.35), abs=1e-6)  # gain max(0.6, 1)


def test_a_guided_approach_is_slower_than_the_servo_asks():
    b, part = bench_without_the_part_mask(standoff_m=1.2, max_speed_m_s=0.2)
    speeds = [b.tick().command.speed_m_s for _ in range(20)]
    assert b.events("keypoint_guide")[0].data["active"] is True
    assert max(speeds) <= 0.2 + 1e-9 and max(speeds) > 0.15  # Approaching asks for 0.5 m/s
    b.part_area_pct = 0.2  # a real (small) mask: the guide's cap no longer applies
    out = b.run_until(lambda o: o.command is not None and o.command.speed_m_s > 0.3, max_s=2.0)
    assert out.state == "PART_IBVS" and b.events("keypoint_guide")[-1].data["active"] is False


def test_inside_the_standoff_a_mask_of_a_few_pixels_is_not_approached():
    b = Bench(doubles=Approaching(), part_guide=dict(enabled=True, standoff_m=8.0, min_area_frac=0.1))
    b.run_to_state("PART_IBVS")
    part = b.mission.part
    a_star = next(p.area_pct for s in b.plan.sides for p in s.parts if p.name == part)
    b.part_area_pct = 0.05 * a_star  # seen, but a few pixels of it
    z0 = depth_m(b, part)
    for _ in range(40):
        assert b.tick().state == "PART_IBVS"
    assert depth_m(b, part) == pytest.approx(z0, abs=0.01)  # no approach (the bench's servo asks 0.5 m/s)
    b.part_area_pct = 0.5 * a_star  # a mask that is the part: the approach resumes
    for _ in range(20):
        b.tick()
    assert depth_m(b, part) < z0 - 0.3


def test_the_small_mask_hold_only_acts_inside_the_standoff_and_below_the_fraction():
    from control.servo_task import ServoContext, SmallMaskHold
    from control.types import PoseNed
    pose = PoseNed(0.0, 0.0, -1.0, 0.0)
    T = camera_pose(pose)
    fwd, target_pct = VelocityBodyFrd(0.3, 0.1, 0.0, 0.0), 1.0
    tiny, real = 0.05, 0.2  # mask areas, percent of the image

    def small_mask_held(cmd, T, yaw_rad, area_pct, target_pct, depth_m, standoff_m, min_area_frac):
        ctx = ServoContext(T, yaw_rad, area_pct, target_pct, depth_m, depth_m)
        return SmallMaskHold(standoff_m, min_area_frac).apply(cmd, ctx)
    held = small_mask_held(fwd, T, 0.0, tiny, target_pct, 0.8, 1.2, 0.1)
    assert abs(held.to_ned(0.0) @ T.R[:, 2]) < 1e-9 and held.right_m_s == pytest.approx(0.1)
    assert small_mask_held(fwd, T, 0.0, real, target_pct, 0.8, 1.2, 0.1) == fwd
    assert small_mask_held(fwd, T, 0.0, tiny, target_pct, 1.5, 1.2, 0.1) == fwd
    assert small_mask_held(fwd, T, 0.0, tiny, target_pct, 0.8, 1.2, 0.0) == fwd
