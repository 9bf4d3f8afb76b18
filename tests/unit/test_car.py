"""Procedural cars: the category, spec loading and validation, random cars, geometry, hull."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, Delaunay

from config import ConfigError
from sitl.cars.car import (STYLES, TEMPLATE_CAR, CarSpec, build_car, car_yaml, evaluation_car_names, load_car,
                           random_car, shipped_car_names)
from config.category import car_category

CLASSES = ["background", "body", "window", "wheel", "headlight", "taillight", "mirror_left", "mirror_right"]
INSTANCES = ["background", "body", "window", "wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb", "headlight_l",
             "headlight_r", "taillight_l", "taillight_r", "mirror_l", "mirror_r"]
KEYPOINTS = ["wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb", "headlight_l", "headlight_r", "taillight_l",
             "taillight_r", "mirror_l", "mirror_r", "windshield_ul", "windshield_ur", "rearwindow_ul",
             "rearwindow_ur"]
SHAPE_FIELDS = [f.name for f in dataclasses.fields(CarSpec) if f.name.endswith("_m")]


# --- category --------------------------------------------------------------------------------


def test_category_ids_and_lookups():
    cat = car_category()
    assert list(cat.classes) == CLASSES
    assert list(cat.instance_names) == INSTANCES
    assert list(cat.keypoint_names) == KEYPOINTS
    assert cat.instance_id("wheel_rb") == 6 and cat.class_id("mirror_right") == 7
    assert cat.class_of_instance("wheel_lb") == cat.class_id("wheel")
    assert cat.class_of_instance("mirror_l") == cat.class_id("mirror_left")
    assert cat.instance_to_class_lut().tolist() == [0, 1, 2, 3, 3, 3, 3, 4, 4, 5, 5, 6, 7]
    assert [cat.instances[i].name for i in cat.keypoint_instance_ids()[:10]] == KEYPOINTS[:10]
    assert {cat.instances[i].name for i in cat.keypoint_instance_ids()[10:]} == {"window"}
    with pytest.raises(KeyError, match="unknown instance 'wheel_x'"):
        cat.instance_id("wheel_x")


def test_category_rejects_a_keypoint_on_an_unknown_instance(tmp_path):
    from config.category import load_category

    bad = tmp_path / "cat.yaml"
    bad.write_text("classes: [background, body]\ninstances: [{name: background, class_name: background}]\n"
                   "keypoints: [{name: k, instance: nope}]\n")
    with pytest.raises(ConfigError, match=r"cat\.yaml.*unknown instance 'nope'"):
        load_category(bad)


# --- shipped cars and loading ----------------------------------------------------------------


def test_thirteen_shipped_cars_load_and_build():
    names = shipped_car_names()
    assert len(names) == 13 and TEMPLATE_CAR in names and "sedan" in names
    assert len(evaluation_car_names()) == 12 and TEMPLATE_CAR not in evaluation_car_names()
    styles = {load_car(n).style for n in names}
    assert styles == set(STYLES)
    for name in names:
        model = build_car(load_car(name))
        assert {p.instance for p in model.parts} == set(INSTANCES[1:])
        assert list(model.keypoints_car_m) == KEYPOINTS
        assert len({p.name for p in model.parts}) == len(model.parts)  # every part its own geom


def test_load_car_accepts_a_path():
    path = Path(__file__).resolve().parents[2] / "config" / "cars" / "van_a.yaml"
    assert load_car(path) == load_car("van_a") == load_car("van_a.yaml")
    with pytest.raises(ConfigError, match="file not found"):
        load_car("no/such/car.yaml")


def test_unknown_car_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError) as err:
        load_car("batmobile")
    assert err.value.key == "batmobile"
    assert "template" in str(err.value) and "pickup_a" in str(err.value)


@pytest.mark.parametrize("text, key, message", [
    ("length_m: [4.5\n", "", "malformed YAML"),
    ("lenght_m: 4.5\n", "lenght_m", "unknown key"),
    ("length_m: long\n", "length_m", "expected a number"),
    ("style: limousine\n", "style", "must be one of"),
    ("width_m: 9.0\n", "width_m", "must be <="),
    ("body_rgb: [0.5, 1.5, 0.2]\n", "body_rgb", "must be <= 1.0"),
    ("body_rgb: [0.5, 0.2]\n", "body_rgb", "expected 3 items"),
    ("cabin_width_m: 2.0\nwidth_m: 1.8\n", "CarSpec", "cabin_width_m"),
    ("hood_length_m: 2.5\n", "CarSpec", "roof too short"),
    ("track_m: 1.2\n", "CarSpec", "track_m/2 + wheel_width_m/2"),
    ("wheel_radius_m: 0.5\n", "CarSpec", "wheel_radius_m"),
    ("headlight_inset_m: 0.05\n", "CarSpec", "headlight_inset_m"),
])
def test_bad_car_yaml_names_file_and_key(tmp_path, text, key, message):
    path = tmp_path / "bad_car.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_car(path)
    assert err.value.source == str(path) and err.value.key == key
    assert message in str(err.value)


def test_evaluation_cars_differ_in_shape():
    specs = {n: load_car(n) for n in evaluation_car_names() + [TEMPLATE_CAR]}
    for (a, sa), (b, sb) in itertools.combinations(specs.items(), 2):
        diff = max(abs(getattr(sa, f) - getattr(sb, f)) for f in SHAPE_FIELDS)
        assert diff >= 0.1, f"{a} and {b} differ by only {diff:.3f} m in shape"


# --- random cars -----------------------------------------------------------------------------


def test_random_car_is_deterministic_for_a_seed():
    assert random_car(np.random.default_rng(7)) == random_car(np.random.default_rng(7))
    assert random_car(np.random.default_rng(7)) != random_car(np.random.default_rng(8))
    assert random_car(np.random.default_rng(3), "van").style == "van"
    with pytest.raises(ValueError, match="style must be one of"):
        random_car(np.random.default_rng(3), "tank")


def test_random_cars_are_valid_and_cover_the_distribution():
    rng = np.random.default_rng(2024)
    specs = [random_car(rng) for _ in range(300)]  # CarSpec.__post_init__ validates each
    assert {s.style for s in specs} == set(STYLES)
    assert 0.2 < np.mean([s.mirror_rgb == s.body_rgb for s in specs]) < 0.8
    lengths = [s.length_m for s in specs]
    assert max(lengths) - min(lengths) > 1.5
    for s in specs[:40]:
        build_car(s)


def test_car_yaml_loads_back_bit_for_bit(tmp_path):
    for i, style in enumerate(STYLES):
        spec = random_car(np.random.default_rng([i, 9]), style)
        path = tmp_path / f"{style}.yaml"
        path.write_text(car_yaml(spec, "a random car\nsecond line"))
        assert path.read_text().startswith("# a random car\n# second line\nstyle: ")
        assert load_car(path) == spec


# --- geometry --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["template", "pickup_a", "van_b", "compact"])
def test_car_frame_conventions(name):
    model = build_car(load_car(name))
    s, kp = model.spec, model.keypoints_car_m
    pts = model.hull_points_car_m
    # z down, on the ground (wheel rims are circumscribed polygons: up to 1 cm below)
    assert 0.0 <= pts[:, 2].max() < 0.01 and pts[:, 2].min() == pytest.approx(-s.height_m)
    assert kp["headlight_l"][0] > s.length_m / 2 > -s.length_m / 2 > kp["taillight_r"][0]  # x forward
    for left, right in [("wheel_lf", "wheel_rf"), ("mirror_l", "mirror_r"), ("windshield_ul", "windshield_ur")]:
        assert kp[left][1] < 0 < kp[right][1]  # y to the right
        assert kp[left] == pytest.approx(kp[right] * [1, -1, 1])  # mirror-symmetric
    assert kp["wheel_lf"][0] > kp["wheel_lb"][0]
    assert kp["windshield_ul"][0] > kp["rearwindow_ul"][0]
    assert kp["wheel_lf"][2] == pytest.approx(-s.wheel_radius_m)


def test_keypoints_lie_on_the_hull_surface_or_inside_their_part():
    for name in shipped_car_names():
        model = build_car(load_car(name))
        for kp_name, p in model.keypoints_car_m.items():
            d = model.distance_to_hull_m(p)
            assert -model.keypoint_tolerance_m[kp_name] - 0.35 < d < 0.02, (name, kp_name, d)


def test_keypoint_normals_point_out_of_the_car():
    model = build_car(load_car("pickup_b"))
    for name, n in model.keypoint_normals_car.items():
        if name.startswith("mirror_"):
            assert not n.any()
            continue
        assert np.linalg.norm(n) == pytest.approx(1.0)
        p = model.keypoints_car_m[name]
        assert model.distance_to_hull_m(p + 0.3 * n) > model.distance_to_hull_m(p - 0.3 * n), name


def test_distance_to_hull_sign_and_value():
    model = build_car(load_car(TEMPLATE_CAR))
    s = model.spec
    assert model.distance_to_hull_m([0.0, 0.0, -0.5]) < -0.3
    front = model.hull_points_car_m[:, 0].max()
    assert model.distance_to_hull_m([front + 2.0, 0.0, -0.5]) == pytest.approx(2.0, abs=1e-6)
    assert model.distance_to_hull_m([0.0, 0.0, -s.height_m - 1.0]) == pytest.approx(1.0, abs=1e-6)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-4, -2.5, -2.5], [4, 2.5, 0.5], (400, 3))
    d = model.distance_to_hull_m(pts)
    inside = Delaunay(model.hull_points_car_m).find_simplex(pts) >= 0
    assert inside.any() and (~inside).any()
    assert np.array_equal(d < 0, inside)
    # outside distances are true distances: between the farthest facet plane and the nearest vertex
    nearest_vertex = np.linalg.norm(pts[:, None] - model.hull_points_car_m[None], axis=-1).min(1)
    planes = ConvexHull(model.hull_points_car_m).equations
    plane_max = (pts @ planes[:, :3].T + planes[:, 3]).max(axis=1)
    assert np.all(d[~inside] <= nearest_vertex[~inside] + 1e-9)
    assert np.all(d[~inside] >= plane_max[~inside] - 1e-9)
    assert np.allclose(d[inside], plane_max[inside])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), style=st.sampled_from((None,) + STYLES))
def test_any_seed_gives_a_buildable_car(seed, style):
    spec = random_car(np.random.default_rng(seed), style)
    model = build_car(spec)
    assert style is None or spec.style == style
    assert model.distance_to_hull_m([0.0, 0.0, -spec.belt_height_m / 2]) < 0
