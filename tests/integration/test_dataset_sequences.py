"""Image sequences of `dataset synth --sequences`: the camera path (no rendering), the set, eval with fusion."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from app.cli.cli import main as cli_main
from control.geometry import PinholeCamera, Pose
from sitl.cars.car import build_car, load_car
from sitl.datagen.dataset import read_info, read_samples
from sitl.datagen.dataset_sequences import PathRanges, PathSampler, follow_heading, shake_offsets, synthesize_sequences
from sitl.datagen.viewpoints import CarExtent, aim_in_image, clear_of_car

pytestmark = pytest.mark.slow

PERIOD_S = 1 / 30
TILT_RAD = math.radians(10.0)
CAMERA = PinholeCamera.from_intrinsics(80.0, 80.0, 79.5, 59.5, 160, 120)  # the default camera at 160x120
SIZE = (160, 120)
CARS = ["sedan", "van_a"]


@pytest.fixture(scope="module")
def sedan_extent() -> CarExtent:
    return CarExtent.of(build_car(load_car("sedan")))


def path_sampler(extent, hfov_rad=CAMERA.hfov_rad, vfov_rad=CAMERA.vfov_rad) -> PathSampler:
    return PathSampler(extent, TILT_RAD, hfov_rad, vfov_rad)


def rotation_angle_rad(a: Pose, b: Pose) -> float:
    return math.acos(np.clip((np.trace(a.R.T @ b.R) - 1) / 2, -1.0, 1.0))


def steps(poses) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation angle (rad) between consecutive poses."""
    return (np.array([np.linalg.norm(b.t - a.t) for a, b in zip(poses, poses[1:])]),
            np.array([rotation_angle_rad(a, b) for a, b in zip(poses, poses[1:])]))


# --- the camera path -------------------------------------------------------------------------


def test_max_step_is_a_few_centimetres_and_under_two_degrees_at_30_hz():
    step_m, step_rad = PathRanges().max_step(PERIOD_S)
    assert PathRanges().speed_m_s[1] * PERIOD_S < step_m < 0.05 and 0 < math.degrees(step_rad) < 2.0


@pytest.mark.parametrize("seed", range(6))
def test_paths_move_smoothly_keep_the_car_in_view_and_clear_of_it(sedan_extent, seed):
    ranges, frames = PathRanges(), 30
    path = path_sampler(sedan_extent).sample(frames, PERIOD_S, np.random.default_rng(seed))
    assert len(path.T_car_cam) == frames
    step_m, step_rad = steps(path.T_car_cam)
    bound_m, bound_rad = ranges.max_step(PERIOD_S)
    assert step_m.max() <= bound_m + 1e-12 and step_rad.max() <= bound_rad + 1e-12
    duration_s = (frames - 1) * PERIOD_S
    travel_m = np.linalg.norm(path.T_car_cam[-1].t - path.T_car_cam[0].t)
    assert travel_m >= 0.95 * ranges.speed_m_s[0] * duration_s - 2 * math.sqrt(3) * ranges.shake_m  # it moves
    assert ranges.speed_m_s[0] <= path.speed_m_s <= ranges.speed_m_s[1]
    assert np.abs(path.yaw_rate_rad_s).max() <= math.radians(ranges.yaw_rate_deg_s) + 1e-9
    for T in path.T_car_cam:
        assert clear_of_car(sedan_extent, T.t)
        assert aim_in_image(T, path.aim_car_m, CAMERA.hfov_rad, CAMERA.vfov_rad, ranges.aim_in_image_frac)


def test_paths_are_seeded(sedan_extent):
    draw = lambda s: path_sampler(sedan_extent).sample(10, PERIOD_S, np.random.default_rng(s))  # noqa: E731
    a, b, c = draw(4), draw(4), draw(5)
    assert all(np.array_equal(x.as_matrix(), y.as_matrix()) for x, y in zip(a.T_car_cam, b.T_car_cam))
    assert not np.allclose(a.T_car_cam[0].t, c.T_car_cam[0].t)


def test_heading_follows_the_bearing_at_a_limited_rate_and_the_short_way_round():
    limit = math.radians(20.0)
    jump = np.r_[0.0, np.full(299, math.radians(90.0))]  # the bearing jumps by 90 deg (4.5 s at the limit)
    yaw = follow_heading(jump, PERIOD_S, 3.0, limit)
    assert np.abs(np.diff(yaw)).max() <= limit * PERIOD_S + 1e-12
    assert yaw[1] == pytest.approx(limit * PERIOD_S) and yaw[-1] == pytest.approx(math.radians(90.0), abs=1e-3)
    across = np.r_[math.radians(179.0), np.full(20, math.radians(-179.0))]  # 2 deg across +-180
    yaw = follow_heading(across, PERIOD_S, 3.0, limit)
    assert np.all(np.diff(yaw) >= 0) and yaw[-1] - yaw[0] < math.radians(2.0) + 1e-9


def test_shake_stays_within_its_amplitude_and_is_not_constant():
    ranges = PathRanges()
    shake = shake_offsets(np.arange(300) * PERIOD_S, np.random.default_rng(0), ranges)
    amplitude = np.r_[[ranges.shake_m] * 3, [math.radians(ranges.shake_deg)] * 3]
    assert np.all(np.abs(shake) <= amplitude + 1e-15) and np.all(np.ptp(shake, axis=0) > 0.5 * amplitude)


def test_a_camera_that_cannot_keep_the_car_in_view_says_so(sedan_extent):
    with pytest.raises(RuntimeError, match="no camera path of 10 frames kept the car in view"):
        path_sampler(sedan_extent, vfov_rad=1e-4).sample(10, PERIOD_S, np.random.default_rng(0))


# --- the set ---------------------------------------------------------------------------------


def make_set(out, seed=3, sequences=3, frames=5):
    return synthesize_sequences(out, sequences, frames, seed, cars=CARS, size=SIZE, progress=False)


@pytest.fixture(scope="module")
def seq_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "set"
    return out, make_set(out)


def by_sequence(samples) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for s in samples:
        out.setdefault(s["sequence"]["id"], []).append(s)
    return out


def test_every_sample_names_its_sequence_and_frame_in_order_with_its_stamp(seq_set):
    out, result = seq_set
    info, samples = read_info(out), read_samples(out)
    assert result["images"] == info["count"] == info["written"] == len(samples) == 15 and info["complete"]
    assert info["sequences"] == {"count": 3, "frames": 5, "frame_period_s": pytest.approx(PERIOD_S)}
    assert info["views"]["kind"] == "sequences" and info["views"]["path"] == json.loads(
        json.dumps(dataclasses.asdict(PathRanges())))
    assert info["command"] == "mavinspect dataset synth --sequences 3 --frames 5 --seed 3 --cars sedan van_a " \
                              "--width 160 --height 120"
    assert [s["index"] for s in samples] == list(range(15))
    assert [(s["sequence"]["id"], s["sequence"]["frame"]) for s in samples] == [(k, j) for k in range(3)
                                                                               for j in range(5)]
    assert [s["stamp_s"] for s in samples] == [round(j * PERIOD_S, 6) for _ in range(3) for j in range(5)]
    assert {s["view"]["kind"] for s in samples} == {"sequence"}


def test_frames_of_a_sequence_share_the_car_and_scene_and_sequences_cycle_the_cars(seq_set):
    out, _ = seq_set
    seqs = by_sequence(read_samples(out))
    assert [seqs[k][0]["car"]["name"] for k in range(3)] == ["sedan", "van_a", "sedan"]
    for k, frames in seqs.items():
        for key in ("car", "scene", "T_world_car"):
            assert all(f[key] == frames[0][key] for f in frames), (k, key)
        assert frames[0]["car"]["block"] == k
    assert seqs[0][0]["scene"] != seqs[2][0]["scene"]  # the same car, another scene


def test_consecutive_camera_poses_are_close_and_the_car_stays_in_view(seq_set):
    out, _ = seq_set
    bound_m, bound_rad = PathRanges().max_step(PERIOD_S)
    for k, frames in by_sequence(read_samples(out)).items():
        poses = [Pose.from_matrix(np.array(f["T_world_cam"])) for f in frames]
        step_m, step_rad = steps(poses)
        assert step_m.max() <= bound_m + 1e-5 and step_rad.max() <= bound_rad + 1e-5, k
        assert step_m.min() > 0, k
        T_world_car = Pose.from_matrix(np.array(frames[0]["T_world_car"]))
        for f, T_world_cam in zip(frames, poses):
            assert f["bbox_px"] is not None and f["visible_parts"].get("body", 0) >= 20, (k, f["index"])
            T_car_cam = T_world_car.inverse() @ T_world_cam
            assert aim_in_image(T_car_cam, np.array(f["view"]["aim_car_m"]), CAMERA.hfov_rad, CAMERA.vfov_rad,
                                PathRanges().aim_in_image_frac + 1e-3)


def files_of(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def test_same_seed_gives_identical_files_and_another_seed_does_not(seq_set, tmp_path):
    out, _ = seq_set
    make_set(tmp_path / "again")
    assert files_of(tmp_path / "again") == files_of(out)
    assert all((tmp_path / "again" / f).read_bytes() == (out / f).read_bytes() for f in files_of(out))
    make_set(tmp_path / "other", seed=4, sequences=1, frames=2)
    assert (tmp_path / "other/images/000000.jpg").read_bytes() != (out / "images/000000.jpg").read_bytes()


def test_cli_writes_sequences_at_a_given_frame_period(tmp_path, capsys):
    out = tmp_path / "cli"
    assert cli_main(["dataset", "synth", "--out", str(out), "--sequences", "1", "--frames", "3", "--width", "160",
                     "--frame-period-s", "0.1", "--cars", "sedan"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (result["images"], result["sequences"], result["frames"]) == (3, 1, 3)
    assert [s["stamp_s"] for s in read_samples(out)] == [0.0, 0.1, 0.2]
    assert read_info(out)["command"] == ("mavinspect dataset synth --sequences 1 --frames 3 --seed 0 "
                                         "--frame-period-s 0.1 --cars sedan --width 160 --height 120")


@pytest.mark.parametrize("argv, message", [
    (["--sequences", "2", "--count", "10"], "--count applies to independent views"),
    (["--sequences", "2", "--no-grid"], "--no-grid applies to independent views"),
    (["--frames", "4"], "--frames needs --sequences"),
    (["--count", "2", "--frame-period-s", "0.1"], "--frame-period-s needs --sequences"),
    (["--sequences", "0"], "--sequences must be an integer >= 1, got 0"),
    (["--sequences", "1", "--frames", "0"], "--frames must be an integer >= 1, got 0"),
    (["--sequences", "1", "--frame-period-s", "0"], "--frame-period-s must be a number in 0.001..1.0, got 0.0"),
    (["--sequences", "1000", "--frames", "1000"], "--sequences x --frames must be at most 999999"),
])
def test_bad_sequence_options_give_one_clear_line(tmp_path, capsys, argv, message):
    rc = cli_main(["dataset", "synth", "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


# --- eval-perception on the sequences ----------------------------------------------------------


class Recorder:
    """A Perception that answers nothing and records what it was given."""

    def __init__(self, log: list):
        self.calls = []
        log.append(self)

    def process(self, image_rgb, stamp_s, frame_index):
        from perception.types import Detections

        self.calls.append((frame_index, stamp_s))
        h, w = image_rgb.shape[:2]
        return Detections(frame_index, stamp_s, (w, h), np.zeros((h, w), np.uint8), np.full((14, 2), np.nan),
                          np.zeros(14), timings_ms={"total": 0.0})

    def close(self):
        pass


def test_eval_runs_each_sequence_in_frame_order_with_a_fresh_perception_and_its_stamps(seq_set):
    from perception.evaluate import evaluate_set

    out, _ = seq_set
    made: list[Recorder] = []
    result = evaluate_set(out, lambda on: Recorder(made), fusion="both")
    assert result["sequences"] == 3 and set(result["by_fusion"]) == {"off", "on"} and len(made) == 6
    stamps = [round(j * PERIOD_S, 6) for j in range(5)]
    assert all(r.calls == list(zip(range(5), stamps)) for r in made)


def test_eval_with_and_without_fusion_on_the_sequences_with_untrained_networks(seq_set):
    """Mechanics only (random weights): both modes are scored, fusion runs its flow on every frame
    after the first of each sequence and never restarts (the frames are close enough to track)."""
    from config.category import car_category
    from perception.cnn import CnnPerception
    from perception.config import PerceptionConfig
    from perception.evaluate import evaluate_set
    from perception.models.bundle import random_bundle

    out, _ = seq_set
    cat = car_category()
    bundle = random_bundle("lite", cat.keypoint_names, cat.classes, seed=1)
    config = dataclasses.replace(PerceptionConfig(), torch_threads=1)
    made = []

    def make(on):
        made.append(CnnPerception(config, bundle, cat, fusion=on))
        return made[-1]

    result = evaluate_set(out, make, fusion="both")
    assert result["samples"] == 15 and result["sequences"] == 3
    for mode in ("off", "on"):
        scores = result["by_fusion"][mode]
        assert 0.0 <= scores["pixel_accuracy"] <= 1.0 and set(scores["per_class_iou"]) == set(cat.classes)
    assert "flow" in result["by_fusion"]["on"]["timings_ms"] and "flow" not in result["by_fusion"]["off"]["timings_ms"]
    fused = made[3:]
    assert len(fused) == 3 and all(p.fusion.resets == 0 for p in fused)
