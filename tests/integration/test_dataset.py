"""The synthetic training set: viewpoint sampler (no rendering) and `dataset synth` end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.geometry import R_to_euler
from sitl.datagen.viewpoints import (MIN_CLEARANCE_M, MIN_HEIGHT_M, CarExtent, ViewGrid, ViewJitter,
                                     ViewRequest, ViewSampler, footprint_distance_m, grid_subsample, plan_views,
                                     ray_distance_for_clearance)

TILT_RAD = math.radians(10.0)
FOV_RAD = (2 * math.atan(320 / 320), 2 * math.atan(240 / 320))  # the default 640x480, fx = fy = 320


def box_extent(half_l=2.3, half_w=0.95, height=1.45) -> CarExtent:
    """A box-shaped car: exact signed distance to the box, 14 keypoints on its faces."""
    half = np.array([half_l, half_w, height / 2])
    centre = np.array([0.0, 0.0, -height / 2])

    def distance(p):
        q = np.abs(np.asarray(p, float) - centre) - half
        return float(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))

    rng = np.random.default_rng(1)
    faces = rng.uniform(-1, 1, (14, 3)) * half
    faces[:, 0] = np.where(np.arange(14) % 2, half_l, -half_l)  # on the front or back face
    return CarExtent(half_l, half_w, height, faces + centre, tuple(f"kp{i}" for i in range(14)), distance)


def sampler(jitter=ViewJitter(), extent=None) -> ViewSampler:
    return ViewSampler(extent or box_extent(), TILT_RAD, *FOV_RAD, jitter=jitter)


# --- viewpoint sampler -------------------------------------------------------------------------


def test_grid_covers_every_yaw_height_and_distance_without_jitter():
    grid, ext = ViewGrid(), box_extent()
    s = sampler(ViewJitter(0.0, 0.0, 0.0, 0.0), ext)
    rng = np.random.default_rng(0)
    seen = set()
    for flat in range(grid.size):
        v = s.grid_view(flat, rng)
        p = v.T_car_cam.t
        azimuth = round(math.degrees(math.atan2(p[1], p[0])) % 360, 6)
        clearance = footprint_distance_m(p[0], p[1], ext.half_length_m, ext.half_width_m)
        seen.add((azimuth, round(-p[2], 6), round(clearance / ext.half_length_m, 6)))
        roll, pitch, _ = R_to_euler(v.T_car_cam.R @ np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0]]).T)
        assert abs(pitch + TILT_RAD) < 1e-9 and abs(roll) < 1e-9  # the mount's tilt, no roll
        forward = v.T_car_cam.R[:, 2]
        to_car = -p[:2] / np.linalg.norm(p[:2])
        assert forward[:2] @ to_car / np.linalg.norm(forward[:2]) > 0.9999  # yawed at the car
    expected = {(round(360 * i / 32, 6), h, d) for i in range(32) for h in grid.heights_m
                for d in grid.distances_half_lengths}
    assert seen == expected and len(seen) == 576


def test_grid_views_are_jittered_but_stay_near_their_grid_point():
    grid, ext = ViewGrid(), box_extent()
    jit = sampler()  # default jitter
    rng = np.random.default_rng(3)
    for flat in (0, 17, 300, 575):
        a = jit.grid_view(flat, rng).T_car_cam
        b = sampler(ViewJitter(0.0, 0.0, 0.0, 0.0), ext).grid_view(flat, rng).T_car_cam
        assert 0 < np.abs(a.t - b.t).max() <= ViewJitter().position_m + 1e-12
        angle = math.degrees(math.acos(np.clip((np.trace(a.R.T @ b.R) - 1) / 2, -1, 1)))
        assert 0 < angle < 4.0


@pytest.mark.parametrize("kind", ["oblique", "closeup"])
def test_random_views_are_outside_the_car_above_ground_and_aimed_into_the_image(kind):
    ext = box_extent()
    s = sampler(extent=ext)
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = s.sample(ViewRequest(kind), rng)
        p = v.T_car_cam.t
        assert -p[2] >= MIN_HEIGHT_M - 1e-12 and ext.distance_to_hull_m(p) >= MIN_CLEARANCE_M
        p_cam = v.T_car_cam.inverse() @ v.aim_car_m
        assert p_cam[2] > 0 and abs(p_cam[0] / p_cam[2]) < 1.0 and abs(p_cam[1] / p_cam[2]) < 0.75
        if kind == "closeup":
            k = ext.keypoint_names.index(v.keypoint)
            assert 0.3 < np.linalg.norm(p - ext.keypoints_car_m[k]) < 1.75


def test_a_car_bigger_than_the_close_up_range_still_gets_valid_views():
    ext = box_extent(half_l=3.7, half_w=1.3, height=3.1)  # a van
    s = sampler(extent=ext)
    rng = np.random.default_rng(2)
    views = [s.sample(ViewRequest(k), rng) for k in ("oblique", "closeup") * 30]
    assert all(ext.distance_to_hull_m(v.T_car_cam.t) >= MIN_CLEARANCE_M for v in views)


def test_unknown_view_kind_is_an_error():
    with pytest.raises(ValueError, match="unknown view kind 'top'"):
        sampler().sample(ViewRequest("top"), np.random.default_rng(0))


def test_ray_distance_gives_the_requested_footprint_clearance():
    for phi in np.linspace(-math.pi, math.pi, 37):
        r = ray_distance_for_clearance(phi, 1.7, 2.3, 0.9)
        assert footprint_distance_m(r * math.cos(phi), r * math.sin(phi), 2.3, 0.9) == pytest.approx(1.7, abs=1e-9)


# --- planning ----------------------------------------------------------------------------------


@pytest.mark.parametrize("count", [1, 7, 100, 576, 2000])
def test_plan_proportions_and_grid_subsample(count):
    plan = plan_views(count, np.random.default_rng(0))
    kinds = [r.kind for r in plan]
    assert len(plan) == count
    assert kinds.count("grid") == round(0.6 * count) and kinds.count("oblique") == round(0.2 * count)
    grid_idx = [r.grid_index for r in plan if r.kind == "grid"]
    assert all(0 <= i < 576 for i in grid_idx)
    if len(grid_idx) <= 576:
        assert len(set(grid_idx)) == len(grid_idx)  # no grid point twice before the grid is used up


def test_grid_subsample_is_even_over_yaw_height_and_distance():
    grid = ViewGrid()
    idx = grid_subsample(96, np.random.default_rng(5), grid)
    yaw, height, dist = np.array([grid.index(int(i)) for i in idx]).T
    assert np.bincount(yaw, minlength=32).tolist() == [3] * 32
    assert np.bincount(height, minlength=6).tolist() == [16] * 6
    assert np.bincount(dist, minlength=3).tolist() == [32] * 3 and len(set(idx.tolist())) == 96
    full = grid_subsample(2 * 576 + 10, np.random.default_rng(5), grid)
    assert np.bincount(full, minlength=576).min() >= 2


def test_plan_without_grid_is_random_views_only_and_plans_are_seeded():
    plan = plan_views(50, np.random.default_rng(1), use_grid=False)
    assert {r.kind for r in plan} == {"oblique", "closeup"}
    assert plan_views(50, np.random.default_rng(4)) == plan_views(50, np.random.default_rng(4))
    with pytest.raises(ValueError, match="count must be at least 1"):
        plan_views(0, np.random.default_rng(0))


# --- the rendered set --------------------------------------------------------------------------

import json  # noqa: E402

import cv2  # noqa: E402

from app.cli.cli import main as cli_main  # noqa: E402
from sitl.cars.car import build_car, evaluation_car_names, load_car  # noqa: E402
from config.category import car_category  # noqa: E402
from sitl.datagen.dataset import DatasetWriter, Progress, read_info, read_samples, synthesize  # noqa: E402

SIZE = (160, 120)


def files_of(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "set"
    result = synthesize(out, 30, seed=3, size=SIZE, progress=False, views_per_car=8)
    return out, result


def test_files_and_samples_agree(small_set):
    out, result = small_set
    info, samples = read_info(out), read_samples(out)
    cat = car_category()
    assert info["complete"] is True and info["count"] == info["written"] == result["images"] == len(samples) == 30
    assert info["image"]["width_px"], info["image"]["height_px"] == SIZE
    assert info["category"]["keypoints"][0] == {"name": "wheel_lf", "instance": "wheel_lf"}
    assert [s["index"] for s in samples] == list(range(30))
    names = set(files_of(out))
    listed = {s["image"] for s in samples} | {s["labels"] for s in samples} | {s["car"]["file"] for s in samples}
    assert names == listed | {"dataset.json", "samples.jsonl"}
    assert {s["view"]["kind"] for s in samples} == {"grid", "oblique", "closeup"}
    for s in samples:
        rgb = cv2.imread(str(out / s["image"]), cv2.IMREAD_UNCHANGED)
        labels = cv2.imread(str(out / s["labels"]), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (SIZE[1], SIZE[0], 3) and labels.shape == (SIZE[1], SIZE[0]) and labels.dtype == np.uint8
        counts = np.bincount(labels.ravel(), minlength=len(cat.instances))
        assert s["visible_parts"] == {cat.instances[i].name: int(counts[i]) for i in range(1, len(counts)) if counts[i]}
        ys, xs = np.nonzero(labels)
        assert s["bbox_px"] == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
        assert len(s["keypoints"]["uv_px"]) == len(s["keypoints"]["visible"]) == 14
        T = np.array(s["T_world_cam"])
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5) and T[2, 3] < -0.15  # above ground
    for f in {s["car"]["file"] for s in samples}:
        load_car(out / f)  # every car spec reads back


def test_visible_keypoints_lie_on_their_instance_in_the_label_image(small_set):
    """Every visible keypoint whose part spans >= 3 px (so it is rasterised) lies on that part's pixels.

    Part-centre keypoints (wheels, lights, mirrors) must hit their part within a pixel; the window
    keypoints are glass corners behind a pillar, so within 3 px, with the car itself within a pixel.
    """
    out, _ = small_set
    cat = car_category()
    kp_instance = cat.keypoint_instance_ids()
    fx = read_info(out)["camera"]["K"][0][0]
    exact = checked = skipped = 0
    for s in read_samples(out):
        labels = cv2.imread(str(out / s["labels"]), cv2.IMREAD_UNCHANGED)
        car = build_car(load_car(out / s["car"]["file"]))
        T_cam_world = np.linalg.inv(np.array(s["T_world_cam"]))
        T_world_car = np.array(s["T_world_car"])
        for k, (uv, vis) in enumerate(zip(s["keypoints"]["uv_px"], s["keypoints"]["visible"])):
            if not vis:
                continue
            p_cam = (T_cam_world @ T_world_car @ np.r_[car.keypoint_array_car_m()[k], 1.0])[:3]
            part_m = 2 * min(max(p.size) for p in car.parts_of(cat.instances[kp_instance[k]].name))
            if fx * part_m / p_cam[2] < 3.0:
                skipped += 1
                continue
            u, v = int(round(uv[0])), int(round(uv[1]))
            r = 3 if cat.keypoints[k].instance == "window" else 1
            assert kp_instance[k] in labels[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1], \
                (s["index"], cat.keypoint_names[k])
            assert labels[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].any()
            checked += 1
            exact += labels[v, u] == kp_instance[k]
    assert checked > 50 and skipped < checked and exact >= 0.7 * checked


def test_same_seed_gives_identical_files_and_another_seed_does_not(small_set, tmp_path):
    out, _ = small_set
    again = tmp_path / "again"
    synthesize(again, 30, seed=3, size=SIZE, progress=False, views_per_car=8)
    assert files_of(again) == files_of(out)
    assert all((again / f).read_bytes() == (out / f).read_bytes() for f in files_of(out))
    other = tmp_path / "other"
    synthesize(other, 4, seed=4, size=SIZE, progress=False, views_per_car=8)
    assert (other / "images/000000.jpg").read_bytes() != (out / "images/000000.jpg").read_bytes()


def test_default_cars_are_random_or_the_template_never_the_evaluation_cars(tmp_path):
    synthesize(tmp_path / "a", 10, seed=0, size=SIZE, progress=False, views_per_car=1)
    names = [s["car"]["name"] for s in read_samples(tmp_path / "a")]
    assert not set(names) & set(evaluation_car_names())
    assert names[9] == "template" and all(n.startswith("random_") for n in names[:9])
    assert len({s["car"]["file"] for s in read_samples(tmp_path / "a")}) == 10  # a new car per block
    synthesize(tmp_path / "b", 10, seed=0, size=SIZE, progress=False, views_per_car=1, exclude=["template"])
    assert "template" not in {s["car"]["name"] for s in read_samples(tmp_path / "b")}


def test_cars_and_exclude_are_honoured(tmp_path):
    own = tmp_path / "my_car.yaml"
    own.write_text("style: suv\nlength_m: 4.6\n")
    synthesize(tmp_path / "s", 6, seed=1, size=SIZE, progress=False, views_per_car=1,
               cars=["sedan", "coupe", str(own)], exclude=["coupe"])
    samples = read_samples(tmp_path / "s")
    assert [s["car"]["name"] for s in samples] == ["sedan", "my_car"] * 3
    assert load_car(tmp_path / "s" / "cars/sedan.yaml") == load_car("sedan")
    assert load_car(tmp_path / "s" / "cars/my_car.yaml") == load_car(own)
    with pytest.raises(ValueError, match="leaves none"):
        synthesize(tmp_path / "t", 2, seed=1, size=SIZE, progress=False, cars=["sedan"], exclude=["sedan"])


@pytest.mark.parametrize("argv, message", [
    (["--count", "0"], "--count must be an integer in 1..999999, got 0"),
    (["--count", "1000000"], "--count must be an integer in 1..999999"),
    (["--count", "2", "--cars", "no_such_car"], "no_such_car: unknown car"),
    (["--count", "2", "--exclude", "no_such_car"], "no_such_car: unknown car"),
    (["--count", "2", "--width", "8"], "--width must be an integer in 16..4096, got 8"),
])
def test_bad_options_give_one_clear_line(tmp_path, capsys, argv, message):
    rc = cli_main(["dataset", "synth", "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "x" / "samples.jsonl").exists()


def test_cli_writes_a_set_with_the_aspect_kept_and_refuses_a_non_empty_folder(tmp_path, capsys):
    out = tmp_path / "cli"
    assert cli_main(["dataset", "synth", "--out", str(out), "--count", "3", "--width", "160", "--seed", "2"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip().splitlines()[-1])["images"] == 3 and "images/s" in captured.err
    info = read_info(out)
    assert (info["image"]["width_px"], info["image"]["height_px"]) == (160, 120)
    assert info["camera"]["K"][0][0] == pytest.approx(80.0)  # fx scaled with the width
    assert info["command"] == "mavinspect dataset synth --count 3 --seed 2 --width 160 --height 120"
    assert cli_main(["dataset", "synth", "--out", str(out), "--count", "3"]) == 2
    assert "not an empty folder" in capsys.readouterr().err


def test_a_crash_leaves_a_valid_prefix_marked_incomplete(tmp_path, monkeypatch):
    real = DatasetWriter.add_sample

    def failing(self, index, *a, **kw):
        if index == 5:
            raise RuntimeError("disk on fire")
        return real(self, index, *a, **kw)

    monkeypatch.setattr(DatasetWriter, "add_sample", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        synthesize(tmp_path / "c", 12, seed=0, size=SIZE, progress=False)
    info, samples = read_info(tmp_path / "c"), read_samples(tmp_path / "c")
    assert info["complete"] is False and info["written"] == 5 and len(samples) == 5
    with open(tmp_path / "c" / "samples.jsonl", "a") as f:
        f.write('{"index": 5, "ima')  # a line cut short
    assert len(read_samples(tmp_path / "c")) == 5


def test_progress_bar_without_a_terminal_prints_every_tenth():
    import io

    stream = io.StringIO()
    bar = Progress(20, stream=stream)
    for _ in range(20):
        bar.update()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11 and lines[-1].startswith("synth 100%") and "20/20" in lines[-1]


def test_scene_randomisation_has_clutter_in_about_30_percent_and_varied_light():
    from sitl.datagen.dataset_render import CLUTTER_FRACTION, random_setup

    setups = [random_setup(np.random.default_rng([0, 1, b])) for b in range(400)]
    clutter = np.mean([s.clutter for s in setups])
    assert abs(clutter - CLUTTER_FRACTION) < 0.07
    azimuths = np.array([s.lighting.azimuth_deg for s in setups])
    assert azimuths.min() < 30 and azimuths.max() > 330 and np.std([s.car_yaw_rad for s in setups]) > 1.5


# --- part-focused sets (--closeup-fraction, --closeup-keypoints, --closeup-distance-m) ----------

from sitl.datagen.dataset_closeups import CloseupOptions  # noqa: E402
from sitl.datagen.viewpoints import RandomViewRanges, view_proportions  # noqa: E402

pytestmark = pytest.mark.slow


def test_close_ups_aim_only_at_the_named_keypoints_from_the_given_distances():
    ext = box_extent()
    ranges = RandomViewRanges(closeup_keypoints=("kp3", "kp8"), closeup_distance_m=(2.0, 2.5))
    s = ViewSampler(ext, TILT_RAD, *FOV_RAD, ranges=ranges)
    rng = np.random.default_rng(4)
    views = [s.sample(ViewRequest("closeup"), rng) for _ in range(60)]
    assert {v.keypoint for v in views} == {"kp3", "kp8"}
    for v in views:
        k = ext.keypoint_names.index(v.keypoint)
        assert 1.8 < np.linalg.norm(v.T_car_cam.t - ext.keypoints_car_m[k]) < 2.75  # + aim offset and jitter
    with pytest.raises(ValueError, match=r"--closeup-keypoints: unknown keypoint\(s\) kp99 \(known: kp0, kp1"):
        ViewSampler(ext, TILT_RAD, *FOV_RAD, ranges=RandomViewRanges(closeup_keypoints=("kp1", "kp99")))


def test_closeup_fraction_sets_the_plan_and_keeps_the_grid_to_oblique_ratio():
    assert view_proportions(True, 0.5) == {"grid": 0.375, "oblique": 0.125, "closeup": 0.5}
    assert view_proportions(False, 0.8) == {"grid": 0.0, "oblique": pytest.approx(0.2), "closeup": 0.8}
    assert {r.kind for r in plan_views(40, np.random.default_rng(0), closeup_fraction=1.0)} == {"closeup"}
    kinds = [r.kind for r in plan_views(100, np.random.default_rng(0), closeup_fraction=0.5)]
    assert (kinds.count("grid"), kinds.count("oblique"), kinds.count("closeup")) == (38, 12, 50)
    # no option: the very same plan as before it existed
    assert plan_views(100, np.random.default_rng(3), closeup_fraction=None) == plan_views(100, np.random.default_rng(3))
    for bad, match in (({"fraction": 1.5}, "--closeup-fraction must be in"),
                       ({"distance_m": (0.1, 2.0)}, "--closeup-distance-m LO HI"),
                       ({"distance_m": (2.0, 1.0)}, "--closeup-distance-m LO HI")):
        with pytest.raises(ValueError, match=match):
            CloseupOptions(**bad)


def test_a_part_focused_set_records_its_options_and_only_shows_those_parts(small_set, tmp_path):
    out = tmp_path / "parts"
    opts = CloseupOptions(1.0, ("mirror_l", "mirror_r"), (0.6, 1.2))
    synthesize(out, 10, seed=3, size=SIZE, progress=False, views_per_car=5, closeups=opts)
    info, samples = read_info(out), read_samples(out)
    assert info["command"] == ("mavinspect dataset synth --count 10 --seed 3 --width 160 --height 120 "
                               "--closeup-fraction 1 --closeup-keypoints mirror_l mirror_r "
                               "--closeup-distance-m 0.6 1.2")
    assert info["views"]["proportions"] == {"grid": 0.0, "oblique": 0.0, "closeup": 1.0}
    ranges = info["views"]["ranges"]
    assert ranges["closeup_keypoints"] == ["mirror_l", "mirror_r"] and ranges["closeup_distance_m"] == [0.6, 1.2]
    assert set(info["cars"]["never_used"]) == set(evaluation_car_names())
    assert {s["view"]["kind"] for s in samples} == {"closeup"}
    assert {s["view"]["keypoint"] for s in samples} <= {"mirror_l", "mirror_r"}
    mirrors = [sum(n for p, n in s["visible_parts"].items() if p.startswith("mirror")) for s in samples]
    assert np.median(mirrors) > 100  # the aimed-at mirror is large in a 160x120 close-up
    # the default set's dataset.json has no trace of the options
    default = read_info(small_set[0])
    assert "closeup_keypoints" not in default["views"]["ranges"]
    assert "--closeup" not in default["command"] and default["views"]["proportions"]["closeup"] == 0.2


@pytest.mark.parametrize("argv, message", [
    (["--closeup-keypoints", "mirror_l", "wing"], "--closeup-keypoints: unknown keypoint(s) wing (known: wheel_lf"),
    (["--closeup-distance-m", "0.1", "1"], "--closeup-distance-m LO HI: need 0.25 <= LO <= HI <= 6.0 m"),
    (["--closeup-fraction", "-0.1"], "--closeup-fraction must be in [0, 1], got -0.1"),
    (["--sequences", "1", "--closeup-fraction", "1"], "close-up options are for independent views"),
])
def test_bad_closeup_options_give_one_clear_line_and_write_nothing(tmp_path, capsys, argv, message):
    rc = cli_main(["dataset", "synth", "--out", str(tmp_path / "x"), "--count", "2", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
