"""Re-estimation's guards against a CNN's far-side keypoints (mission/induction_guard.py)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from control.geometry import Pose, rot_z
from control.hull import ConvexHullDistance
from control.pose_induction import TemplateModel
from mission.induction_guard import JumpGuard, hidden_keypoints, placement_change


def box_hull():
    return ConvexHullDistance(np.array(list(itertools.product((-2.0, 2.0), (-1.0, 1.0), (-1.5, 0.0))), float))


def test_the_chord_of_a_segment_inside_a_box_is_clipped_at_its_faces():
    hull = box_hull()
    a = np.array([[-5.0, 0, -1], [-5.0, 0, -1], [0.0, -5, -1], [-5.0, 0, -3], [0.0, 0, -1], [0.0, -5, 0.5]])
    b = np.array([[5.0, 0, -1], [-1.0, 0, -1], [0.0, 0.5, -1], [5.0, 0, -3], [0.1, 0, -1], [0.0, 5, 0.5]])
    assert np.allclose(hull.chord_m(a, b), [4.0, 1.0, 1.5, 0.0, 0.1, 0.0])
    assert np.allclose(hull.chord_m(a[0], b), hull.chord_m(np.tile(a[0], (6, 1)), b))  # broadcast


def test_a_far_side_keypoint_is_hidden_and_a_near_side_one_is_not():
    t = TemplateModel.load()
    hull = ConvexHullDistance(t.hull_points_m)
    left_camera = np.array([0.5, -4.5, -2.0])  # abeam the left side (template y is to the right)
    names = ["wheel_lf", "wheel_rf", "mirror_l", "mirror_r", "headlight_l"]
    chord = hidden_keypoints(hull, left_camera, [t.keypoints[n] for n in names] + [None])
    assert chord[-1] == 0.0  # no template point, no verdict
    hidden = {n for n, c in zip(names, chord) if c > 0.4}
    assert hidden == {"wheel_rf", "mirror_r"}, dict(zip(names, chord.round(2)))
    assert hidden_keypoints(None, left_camera, [t.keypoints["wheel_rf"]]).tolist() == [0.0]


@dataclasses.dataclass(frozen=True)
class Placed:
    T_world_template: Pose


def placed(yaw_deg: float, x: float = 0.0) -> Placed:
    return Placed(Pose(rot_z(np.radians(yaw_deg)), np.array([x, 0.0, 0.0])))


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
    from test_mission_harness import T_WORLD_CAR, Bench, Doubles, FakeInduction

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
    kept = m._visible(np.arange(len(names)), Pose(np.eye(3), left))
    dropped = {names[k] for k in set(range(len(names))) - set(kept.tolist())}
    assert {"wheel_rf", "wheel_rb", "mirror_r"} <= dropped and not dropped & {"wheel_lf", "wheel_lb", "mirror_l"}
    event = m._events[-1]
    assert event.kind == "keypoints_hidden" and set(event.data["names"]) == dropped
    turned = dataclasses.replace(m.induction, T_world_template=Pose(rot_z(0.0), T_WORLD_CAR.t))
    assert not m._plausible(turned, 10.0, {"mirror_r": None}, {})
    event = m._events[-1]
    assert event.kind == "reinduction_refused" and event.data["added"] == ["mirror_r"]
    assert event.data["yaw_change_deg"] == 180.0
    assert m._plausible(turned, 10.0 + m.cfg.induction.jump_confirm_s, {}, {})
    assert m._events[-1].kind == "reinduction_jump_accepted"
