"""Mission data: the shipped plan, errors that name file and key, side order, the state table."""

import inspect

import numpy as np
import pytest

from config import ConfigError, config_path
from control.geometry import Pose, rot_z
from mission.controllers import ellipse_corner_waypoints, optical_heading_rad
from mission.machine import Mission
from mission.plan import load_mission
from mission.states import PSEUDO_TARGETS, build_state_table, identify_side, side_route
from mission_bench import SIDE_BEARING_RAD, T_WORLD_CAR, Bench, Doubles, FakeInduction, vantage

SHIPPED = config_path("missions/car_inspection.yaml")


def test_shipped_plan_is_the_default_plan_of_the_design():
    plan, cfg = load_mission()
    assert plan.side_names == ("front", "left", "back", "right")
    parts = {s.name: {p.name: p.area_pct for p in s.parts} for s in plan.sides}
    assert parts == {"front": {"headlight_l": 2.0, "headlight_r": 2.0},
                     "left": {"wheel_lf": 10.0, "wheel_lb": 10.0, "mirror_l": 1.0},
                     "back": {},
                     "right": {"wheel_rf": 10.0, "wheel_rb": 10.0, "mirror_r": 1.0}}
    assert [p.name for p in plan.side("back").available] == ["taillight_l", "taillight_r"]
    # a mirror's keypoint is its housing's centre: its own depth floor keeps the housing's outer end off
    floors = {p.name: p.servo(cfg.part_ibvs).min_depth_m for s in plan.sides for p in s.parts}
    assert floors["mirror_l"] == floors["mirror_r"] == 0.45
    assert floors["wheel_lf"] == floors["headlight_l"] == cfg.part_ibvs.min_depth_m
    # tighter than the evaluation's 25 % A* so that the mean |A - A*| stays near 0.1 % (issue 3)
    assert (cfg.part_ibvs.centroid_tol_pct, cfg.part_ibvs.area_tol_pct) == (5.0, 3.0)
    assert cfg.landing.behaviour == "land" and cfg.stereo.baselines_m[0] > 0
    assert plan.neighbours("front") == ("right", "left")
    assert plan.template_file == "templates/car_template.yaml"


def write_mission(tmp_path, body: str, sides: str | None = None):
    sides = sides if sides is not None else """
sides:
  - {name: front, parts: [{name: headlight_l, area_pct: 2.0}]}
  - {name: back, parts: []}
"""
    p = tmp_path / "m.yaml"
    p.write_text("category_file: categories/car.yaml\ntemplate_file: t.yaml\n" + sides + body)
    return p


@pytest.mark.parametrize("sides, body, key, words", [
    (None, "config:\n  landing: {behaviour: crash}\n", "config.landing.behaviour", "must be one of"),
    (None, "config:\n  part_ibvs: {area_tol_pct: 0}\n", "config.part_ibvs.area_tol_pct", "must be >"),
    (None, "config:\n  stereo: {baselines_m: []}\n", "config.stereo", "baselines_m"),
    (None, "config:\n  takeof: {}\n", "config.takeof", "unknown key"),
    ("sides:\n  - {name: front, parts: [{name: wheel_zz, area_pct: 2}]}\n  - {name: back}\n", "",
     "sides[0].parts[0].name", "unknown part 'wheel_zz'"),
    ("sides:\n  - {name: front, parts: [{name: wheel_lf, area_pct: 200}]}\n  - {name: back}\n", "",
     "sides[0].parts[0].area_pct", "must be <= 100"),
    ("sides:\n  - {name: front, parts: [{name: wheel_lf, area_pct: 2, min_depth_m: -1}]}\n  - {name: back}\n", "",
     "sides[0].parts[0].min_depth_m", "must be >= 0"),
    ("sides:\n  - {name: front, parts: [{name: wheel_lf, area_pct: 2}]}\n  - {name: front}\n", "",
     "sides[1].name", "duplicate side"),
    ("sides:\n  - {name: a, parts: [{name: wheel_lf, area_pct: 2}]}\n"
     "  - {name: b, parts: [{name: wheel_lf, area_pct: 2}]}\n", "",
     "sides[1].parts[0].name", "already asked on side 'a'"),
    ("sides:\n  - {name: a, parts: [{name: wheel_lf, area_pct: 2}]}\n", "", "sides", "two sides"),
    ("sides:\n  - {name: a}\n  - {name: b}\n", "", "sides", "no part"),
])
def test_mistakes_name_file_and_key(tmp_path, sides, body, key, words):
    path = write_mission(tmp_path, body, sides)
    with pytest.raises(ConfigError) as err:
        load_mission(path)
    assert err.value.source == str(path) and err.value.key == key
    assert words in str(err.value)


def test_a_missing_category_file_is_named(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("category_file: nowhere.yaml\ntemplate_file: t.yaml\nsides: []\n")
    with pytest.raises(ConfigError, match="category_file: file not found: nowhere.yaml"):
        load_mission(p)


def test_another_category_is_only_other_data(tmp_path):
    (tmp_path / "box.yaml").write_text(
        "classes: [background, body, label]\n"
        "instances: [{name: background, class_name: background}, {name: body, class_name: body},"
        " {name: label_a, class_name: label}, {name: label_b, class_name: label}]\n"
        "keypoints: [{name: corner, instance: body}, {name: label_a, instance: label_a}]\n")
    p = tmp_path / "box_mission.yaml"
    p.write_text("category_file: box.yaml\ntemplate_file: box_template.yaml\nsides:\n"
                 "  - {name: north, parts: [{name: label_a, area_pct: 5}]}\n"
                 "  - {name: east}\n  - {name: south, parts: [{name: label_b, area_pct: 5}]}\n"
                 "  - {name: west}\n")
    plan, cfg = load_mission(p)
    assert plan.category.instance_id("label_b") == 3
    assert plan.category.keypoint_of_instance("label_a") == "label_a"
    # from a side without parts: both ways need 3 steps, ring order (east, south, west, north) wins
    assert side_route(plan, "east") == ["east", "south", "west", "north"]
    assert side_route(plan, "north") == ["north", "east", "south"]


@pytest.mark.parametrize("start, route", [
    ("front", ["front", "left", "back", "right"]),  # both ways take 3 steps: ring order wins
    ("left", ["left", "front", "right"]),
    ("right", ["right", "front", "left"]),
    ("back", ["back", "right", "front", "left"]),
])
def test_side_route_visits_neighbours_only_and_every_side_with_parts(start, route):
    plan, _ = load_mission()
    assert side_route(plan, start) == route
    for a, b in zip(route, route[1:]):
        assert b in plan.neighbours(a)
    assert {s.name for s in plan.sides if s.parts} <= set(route)


@pytest.mark.parametrize("side, bearing", SIDE_BEARING_RAD.items())
def test_identify_side_from_the_induced_car_frame(side, bearing):
    ind = FakeInduction()
    for jitter in (-0.6, 0.0, 0.6):  # within +-45 deg of the side's bearing
        assert identify_side(ind, vantage(bearing + jitter).t, tuple(SIDE_BEARING_RAD)) == side


@pytest.mark.parametrize("a, b", [("front", "left"), ("left", "back"), ("back", "right"),
                                  ("right", "front")])
def test_corner_waypoint_lies_outside_the_hull_between_the_sides_facing_the_car(a, b):
    ind, margin = FakeInduction(), 2.0
    T_a, T_b = ind.vantage_T_world_cam[a], ind.vantage_T_world_cam[b]
    (wp,) = ellipse_corner_waypoints(ind, a, b, T_a, T_b, margin)
    p_car = T_WORLD_CAR.inverse().apply(wp.t)
    # on the ellipse of semi-axes half-extent + margin (2.2 + 2, 0.9 + 2)
    assert (p_car[0] / 4.2) ** 2 + (p_car[1] / 2.9) ** 2 == pytest.approx(1.0)
    bearing = np.arctan2(p_car[1], p_car[0])
    mid = np.angle(np.exp(1j * SIDE_BEARING_RAD[a]) + np.exp(1j * SIDE_BEARING_RAD[b]))
    assert bearing == pytest.approx(mid)
    to_car = T_WORLD_CAR.t - wp.t
    assert optical_heading_rad(wp) == pytest.approx(np.arctan2(to_car[1], to_car[0]))
    assert wp.t[2] == pytest.approx(T_a.t[2])
    assert np.allclose(wp.R[:, 2][2], T_b.R[:, 2][2])  # the same camera tilt


def test_state_table_is_complete():
    _, cfg = load_mission()
    table = build_state_table(cfg)
    methods = {n for n, _ in inspect.getmembers(Mission, inspect.isfunction)}
    for name, spec in table.items():
        assert f"tick_{name.lower()}" in methods, name
        for target in (spec.on_success, spec.on_failure, spec.on_timeout):
            assert target is None or target in table or target in PSEUDO_TARGETS
        if spec.timeout_s is not None:
            assert spec.on_timeout is not None, name
    # every state but the terminal ones leads somewhere on success
    assert {n for n, s in table.items() if s.on_success is None} == {"LAND", "RETURN"}


def test_a_table_with_an_unknown_target_is_refused(monkeypatch):
    import mission.states as states
    _, cfg = load_mission()
    real = states.StateSpec

    def spoiled(name, *a, **kw):
        spec = real(name, *a, **kw)
        return real(spec.name, spec.timeout_s, "NOWHERE") if name == "DONE" else spec

    monkeypatch.setattr(states, "StateSpec", spoiled)
    with pytest.raises(ValueError, match="DONE: unknown target 'NOWHERE'"):
        states.build_state_table(cfg)


def test_pose_induction_without_a_category_is_refused():
    plan, cfg = load_mission()
    import dataclasses
    with pytest.raises(ValueError, match="no category"):
        Mission(dataclasses.replace(plan, category=None), cfg, None, None)


def test_poses_are_the_geometry_modules():
    assert isinstance(T_WORLD_CAR, Pose) and np.allclose(T_WORLD_CAR.R, rot_z(np.pi))


def test_the_same_mission_flies_another_category(tmp_path):
    test_another_category_is_only_other_data(tmp_path)
    plan, _ = load_mission(tmp_path / "box_mission.yaml")
    doubles = Doubles()
    bearings = {"north": 0.0, "east": np.pi / 2, "south": np.pi, "west": -np.pi / 2}
    doubles.induction = FakeInduction(vantage_T_world_cam={s: vantage(b) for s, b in bearings.items()})
    bench = Bench(plan=plan, doubles=doubles, stereo={"min_keypoints": 2},
                  induction={"min_points": 2})
    bench.run_until(lambda o: o.finished)
    assert bench.events("induced")[0].data["route"] == ["north", "east", "south"]
    assert [e.part for e in bench.events("part_captured")] == ["label_a", "label_b"]
