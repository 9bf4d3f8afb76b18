"""Re-estimation's guards against a CNN's far-side keypoints (mission/induction_guard.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from control.geometry import Pose, rot_z
from control.pose_induction import TemplateModel
from control.pose_induction import induce_vantage_poses
from mission.induction_guard import JumpGuard, hidden_keypoints, placement_change, support_shortfall


@dataclasses.dataclass(frozen=True)
class Placed:
    T_world_template: Pose
    scale: float = 1.0
    hull_world_m: np.ndarray = None


def placed(yaw_deg: float, x: float = 0.0, scale: float = 1.0) -> Placed:
    T = Pose(rot_z(np.radians(yaw_deg)), np.array([x, 0.0, 0.0]))
    return Placed(T, scale, scale * TemplateModel.load().hull_points_m @ T.R.T + T.t)


def test_from_beside_the_car_the_far_side_is_hidden_and_from_the_front_nothing():
    t = TemplateModel.load()
    names = ["wheel_lf", "wheel_rf", "mirror_l", "mirror_r", "headlight_l", "windshield_ur"]
    for induction in (placed(0.0), placed(120.0, x=3.0, scale=1.2)):  # the same car, placed elsewhere
        world = lambda p: induction.scale * np.asarray(p) @ induction.T_world_template.R.T + induction.T_world_template.t  # noqa: E731
        points = [world(t.keypoints[n]) for n in names] + [None]
        left = world([0.5, -4.5, -2.0])  # abeam the left side (template y is to the right)
        hidden = hidden_keypoints(induction, left, points)
        assert {n for n, h in zip(names, hidden) if h} == {"wheel_rf", "mirror_r", "windshield_ur"}
        assert not hidden[-1]  # no template point, no verdict
        for camera in ([6.0, 0.0, -1.0], [3.0, -3.0, -1.0], [0.0, 0.0, -4.0]):  # front, front-left corner, above
            assert not hidden_keypoints(induction, world(camera), points).any()
    assert not hidden_keypoints(None, [0.0, -4.5, -2.0], [t.keypoints["wheel_rf"]]).any()



def test_a_fit_resting_on_its_own_two_point_sample_is_unsupported():
    """The long pickup's case (module docstring): of five points, the best similarity explains two."""
    t = TemplateModel.load()
    truth = lambda n: 1.2 * np.asarray(t.keypoints[n]) + [3.0, -1.0, 0.0]  # noqa: E731 - the car, scale 1.2
    points = {n: truth(n) for n in ("mirror_l", "windshield_ur")}
    # three points a uniformly scaled template cannot reach together with those two (a long wheelbase)
    points |= {"wheel_rf": truth("wheel_rf") + [0.6, 0.0, 0.0], "wheel_rb": truth("wheel_rb") - [0.9, 0.0, 0.0],
               "mirror_r": truth("mirror_r") + [0.0, 0.45, 0.0]}
    fit = induce_vantage_poses(points, t, rng=np.random.default_rng(0))
    assert sum(fit.inliers.values()) == 2
    report = support_shortfall(fit, 3)
    assert report == {"reason": "unsupported", "inliers": sorted(k for k, v in fit.inliers.items() if v),
                      "outliers": sorted(k for k, v in fit.inliers.items() if not v), "min_inliers": 3}
    assert support_shortfall(fit, 2) is None  # the check off
    agreeing = induce_vantage_poses({n: truth(n) for n in ("mirror_l", "windshield_ur", "wheel_lf")}, t,
                                    rng=np.random.default_rng(0))
    assert support_shortfall(agreeing, 3) is None
    two = induce_vantage_poses({n: truth(n) for n in ("mirror_l", "wheel_lf")}, t)
    assert support_shortfall(two, 3) is None  # only two points to fit: nothing more to agree


def test_the_jump_guard_refuses_a_sudden_turn_until_it_persists():
    g = JumpGuard(max_yaw_jump_deg=30.0, max_shift_m=1.0, confirm_s=2.0)
    now = placed(0.0)
    assert placement_change(now, placed(-170.0, 0.5)) == (170.0, 0.5)
    assert g.check(now, placed(20.0, 0.8), 0.0) == (True, {})  # a correction within bounds
    ok, report = g.check(now, placed(90.0), 1.0)
    assert not ok and report == {"yaw_change_deg": 90.0, "shift_m": 0.0, "held_s": 0.0}
    assert not g.check(now, placed(180.0), 2.0)[0]  # another jump: its own clock starts
    assert not g.check(now, placed(170.0), 3.5)[0]  # the same as the 180 one, 1.5 s held
    ok, report = g.check(now, placed(175.0), 4.0)
    assert ok and report["held_s"] == 2.0
    assert g.check(now, placed(0.0, 1.5), 5.0)[0] is False  # a shift alone is a jump too
    assert g.check(now, placed(0.0, 0.2), 5.1)[0]  # back within bounds: the candidate is dropped
    assert g.candidate is None
    assert JumpGuard(0.0, 1.0, 2.0).check(now, placed(180.0), 0.0) == (True, {})  # off
    assert g.check(None, placed(180.0), 0.0) == (True, {})  # nothing to jump from


def test_the_mission_drops_hidden_sightings_and_reports_a_refused_jump():
    from mission_bench import T_WORLD_CAR, Bench, Doubles, FakeInduction

    t = TemplateModel.load()
    doubles = Doubles()
    controllers = doubles.controllers
    world = lambda induction, name: induction.T_world_template.apply(np.asarray(t.keypoints[name]))  # noqa: E731
    doubles.controllers = lambda: dataclasses.replace(controllers(), keypoint_world=world)
    doubles.induction = FakeInduction(hull_world_m=T_WORLD_CAR.apply(t.hull_points_m))
    b = Bench(doubles=doubles)
    b.run_to_state("SIDE_PBVS")
    m = b.mission
    names = m.plan.category.keypoint_names
    left = T_WORLD_CAR.apply(np.array([0.5, -4.5, -2.0]))
    kept = m.car.visible(np.arange(len(names)), Pose(np.eye(3), left))
    dropped = {names[k] for k in set(range(len(names))) - set(kept.tolist())}
    assert {"wheel_rf", "wheel_rb", "mirror_r"} <= dropped and not dropped & {"wheel_lf", "wheel_lb", "mirror_l"}
    assert all(n.endswith(("_r", "_rf", "_rb", "_ur")) for n in dropped)
    event = m._events[-1]
    assert event.kind == "keypoints_hidden" and set(event.data["names"]) == dropped
    turned = dataclasses.replace(m.car.induction, T_world_template=Pose(rot_z(0.0), T_WORLD_CAR.t))
    assert not m.car.plausible(turned, 10.0, {"mirror_r": None}, {})
    event = m._events[-1]
    assert event.kind == "reinduction_refused" and event.data["added"] == ["mirror_r"]
    assert event.data["yaw_change_deg"] == 180.0
    assert m.car.plausible(turned, 10.0 + m.cfg.induction.jump_confirm_s, {}, {})
    assert m._events[-1].kind == "reinduction_jump_accepted"
    # a fit explaining 2 of its 5 points does not replace the estimate, however small its move
    lonely = dataclasses.replace(m.car.induction, inliers={"mirror_l": True, "windshield_ur": True, "wheel_rf": False,
                                                           "wheel_rb": False, "mirror_r": False})
    assert m.car.plausible(lonely, 20.0, {}, {})  # the rule is off by default
    m.car.cfg = dataclasses.replace(m.car.cfg, induction=dataclasses.replace(m.car.cfg.induction,
                                                                             min_reinduction_inliers=3))
    assert not m.car.plausible(lonely, 20.0, {}, {"wheel_rb": None})
    event = m._events[-1]
    assert event.kind == "reinduction_refused" and event.data["reason"] == "unsupported"
    assert event.data["outliers"] == ["mirror_r", "wheel_rb", "wheel_rf"] and event.data["refined"] == ["wheel_rb"]
