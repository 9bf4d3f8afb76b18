"""Re-estimation's guards against a CNN's far-side keypoints (mission/induction_guard.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from control.geometry import Pose, rot_z
from control.pose_induction import TemplateModel
from mission.induction_guard import JumpGuard, hidden_keypoints, placement_change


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
