"""CnnPerception end to end with stand-in networks of known behaviour, instance resolution, missing weights.

The stand-ins read a colour-coded synthetic car (each class its colour), so the cascade's
geometry - the stage-1 box, the crop, the paste back, the keypoint mapping, the
instances - is checked against exact ground truth without trained weights.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from perception.cnn import CnnPerception
from perception.config import FusionConfig, InstanceConfig, PerceptionConfig
from perception.instances import InstanceResolver
from perception.models.bundle import MissingWeightsError, load_bundle, random_bundle
from perception.types import Detections

from cnn_doubles import CAT, H, W, colour_bundle, iou, synthetic_car


@pytest.mark.parametrize("grid", [(640, 480), (320, 240)])
def test_the_cascade_finds_the_parts_and_keypoints_where_they_are(grid):
    img, truth, centres = synthetic_car()
    cfg = PerceptionConfig(fusion=FusionConfig(size_px=grid))
    perc = CnnPerception(cfg, colour_bundle(), CAT, fusion=False)
    d = perc.process(img, 1.25, 7)
    assert d.frame_index == 7 and d.stamp_s == 1.25 and d.image_size == (W, H)
    assert d.instance_labels.shape == (H, W) and d.instance_labels.dtype == np.uint8
    x0, y0, x1, y1 = d.car_box_px
    assert abs(x0 - 180) <= 4 and abs(y0 - 150) <= 4 and abs(x1 - 461) <= 4 and abs(y1 - 348) <= 4
    for name in ("body", "window", "wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb", "mirror_l", "mirror_r"):
        i = CAT.instance_id(name)
        floor = 0.6 if name.startswith("mirror") else 0.8
        assert iou(d.instance_labels == i, truth == i) > floor, name
        assert 0 < d.instance_conf[name] <= 1
    for name, uv in centres.items():
        k = CAT.keypoint_id(name)
        assert d.keypoint_conf[k] > 0.8
        assert np.linalg.norm(d.keypoints_px[k] - uv) < 2.0, name
    assert d.keypoint_conf[CAT.keypoint_id("headlight_l")] == 0.0
    assert {"car_segmenter", "part_segmenter", "keypoints", "instances", "total"} <= set(d.timings_ms)


def test_a_frame_without_a_car_detects_nothing():
    perc = CnnPerception(PerceptionConfig(), colour_bundle(), CAT, fusion=True)
    d = perc.process(np.full((H, W, 3), 128, np.uint8), 0.0, 0)
    assert d.car_box_px is None and not d.car_mask.any()
    assert np.isnan(d.keypoints_px).all() and (d.keypoint_conf == 0).all()
    assert "part_segmenter" not in d.timings_ms


def test_fusion_runs_across_frames_and_keeps_the_parts():
    img, truth, _ = synthetic_car()
    perc = CnnPerception(PerceptionConfig(), colour_bundle(), CAT, fusion=True)
    for i in range(3):
        shifted = np.roll(img, 2 * i, axis=1)
        d = perc.process(shifted, i / 30, i)
    assert d.timings_ms["flow"] > 0 and perc.fusion.resets == 0
    i = CAT.instance_id("wheel_rb")
    assert iou(d.instance_labels == i, np.roll(truth, 4, axis=1) == i) > 0.75


def test_random_networks_satisfy_the_perception_contract():
    bundle = random_bundle("lite", CAT.keypoint_names, CAT.classes, seed=1)
    perc = CnnPerception(PerceptionConfig(), bundle, CAT)
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    d = perc.process(img, 0.5, 3)
    assert isinstance(d, Detections)
    assert d.keypoints_px.shape == (14, 2) and d.keypoint_conf.shape == (14,)
    assert ((d.keypoint_conf >= 0) & (d.keypoint_conf <= 1)).all()
    assert d.instance_labels.shape == (240, 320) and d.instance_labels.max() < len(CAT.instances)
    with pytest.raises(ValueError, match="RGB uint8"):
        perc.process(img.astype(np.float32), 0.5, 4)
    perc.close()


def test_missing_weights_say_which_file_and_how_to_train_it(tmp_path):
    with pytest.raises(MissingWeightsError) as err:
        CnnPerception(PerceptionConfig(weights_dir=str(tmp_path / "w")), category=CAT)
    msg = str(err.value)
    assert str(tmp_path / "w" / "keypoints" / "best.pt") in msg and "mavinspect train keypoints" in msg
    with pytest.raises(MissingWeightsError, match="segmentation --stage 1"):
        (tmp_path / "w" / "keypoints").mkdir(parents=True)
        _save_random(tmp_path / "w" / "keypoints" / "best.pt", "keypoints", CAT.keypoint_names)
        load_bundle(tmp_path / "w", "lite")


def test_networks_for_another_category_are_refused():
    bundle = colour_bundle()
    wrong = dataclasses.replace(bundle, parts=dataclasses.replace(bundle.parts, names=("background", "head")))
    with pytest.raises(ValueError, match="class names"):
        CnnPerception(PerceptionConfig(), wrong, CAT)


def _save_random(path, kind, names):
    from perception.models import build_keypoint_net, save_checkpoint

    save_checkpoint(path, build_keypoint_net("lite", len(names)), arch="lite", kind=kind, names=names,
                    input_size=(128, 128), meta={"stage": 2})


# --- instance resolution -------------------------------------------------------------------


def wheel_scene():
    """Class labels with four wheel discs, and the four wheel keypoints at their centres."""
    cls = np.zeros((120, 200), np.uint8)
    cls[30:90, 20:180] = CAT.class_id("body")
    centres = [(40, 85), (160, 85), (75, 88), (125, 88)]  # lf, rf, lb, rb
    for u, v in centres:
        cv2.circle(cls, (u, v), 9, CAT.class_id("wheel"), -1)
    uv = np.full((14, 2), np.nan)
    conf = np.zeros(14)
    for name, c in zip(("wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb"), centres):
        uv[CAT.keypoint_id(name)], conf[CAT.keypoint_id(name)] = c, 0.9
    return cls, uv, conf, centres


def test_wheel_components_take_the_instance_of_their_keypoint():
    cls, uv, conf, centres = wheel_scene()
    res = InstanceResolver(CAT).resolve(cls, uv, conf)
    for name, (u, v) in zip(("wheel_lf", "wheel_rf", "wheel_lb", "wheel_rb"), centres):
        assert res.labels[v, u] == CAT.instance_id(name)
        assert res.conf[name] == pytest.approx(0.9)
    swapped = uv.copy()
    a, b = CAT.keypoint_id("wheel_lf"), CAT.keypoint_id("wheel_rf")
    swapped[[a, b]] = swapped[[b, a]]
    res = InstanceResolver(CAT).resolve(cls, swapped, conf)
    assert res.labels[85, 40] == CAT.instance_id("wheel_rf") and res.labels[85, 160] == CAT.instance_id("wheel_lf")


def test_a_split_wheel_stays_one_instance_and_noise_or_unmatched_parts_read_as_body():
    cls, uv, conf, _ = wheel_scene()
    cls[75:100, 40] = CAT.class_id("body")  # cut wheel_lf in two
    cls[5:8, 5:8] = CAT.class_id("wheel")  # 9 px of noise, far from any keypoint
    conf[CAT.keypoint_id("wheel_rb")] = 0.1  # not confident,
    conf[CAT.keypoint_id("wheel_lb")] = 0.1  # and neither is its sibling: neither disc can be resolved
    res = InstanceResolver(CAT, InstanceConfig(min_component_px=12)).resolve(cls, uv, conf)
    lf = CAT.instance_id("wheel_lf")
    assert res.labels[85, 36] == lf and res.labels[85, 44] == lf
    assert res.labels[6, 6] == CAT.instance_id("body")  # noise: car pixels of no known part
    assert res.labels[88, 125] == CAT.instance_id("body") and res.labels[88, 75] == CAT.instance_id("body")
    assert "wheel_rb" not in res.conf and res.unresolved_px > 9
    # one wheel without a confident keypoint and one disc left: the disc is that wheel, its doubt kept
    conf[CAT.keypoint_id("wheel_lb")] = 0.9
    res = InstanceResolver(CAT, InstanceConfig(min_component_px=12)).resolve(cls, uv, conf)
    assert res.labels[88, 125] == CAT.instance_id("wheel_rb") and res.conf["wheel_rb"] == pytest.approx(0.1)


def test_a_class_with_no_confident_keypoint_uses_its_likeliest_ones():
    """A close-up of a car's front: both headlights segmented, the keypoint network unsure of both
    (17 of 131 such close-up frames): each takes the component its keypoint lies on, with its doubt."""
    cls = np.zeros((120, 200), np.uint8)
    cls[20:110, 10:190] = CAT.class_id("body")
    cls[50:70, 30:80] = cls[50:70, 120:170] = CAT.class_id("headlight")
    uv, conf = np.full((14, 2), np.nan), np.zeros(14)
    for name, c, k in (("headlight_l", (145, 60), 0.2), ("headlight_r", (55, 60), 0.15)):
        uv[CAT.keypoint_id(name)], conf[CAT.keypoint_id(name)] = c, k
    res = InstanceResolver(CAT).resolve(cls, uv, conf)
    assert res.labels[60, 145] == CAT.instance_id("headlight_l") and res.labels[60, 55] == CAT.instance_id("headlight_r")
    assert res.conf["headlight_l"] == pytest.approx(0.2) and res.conf["headlight_r"] == pytest.approx(0.15)
    conf[:] = 0.0  # no keypoint at all: nothing tells the sides apart
    res = InstanceResolver(CAT).resolve(cls, uv, conf)
    assert (res.labels[50:70, 30:80] == CAT.instance_id("body")).all()


def test_a_far_keypoint_does_not_claim_a_component():
    cls, uv, conf, _ = wheel_scene()
    uv[CAT.keypoint_id("wheel_lf")] = (40, 10)  # 75 px away, above the car
    res = InstanceResolver(CAT, InstanceConfig(max_match_dist_frac=0.2)).resolve(cls, uv, conf)
    assert res.labels[85, 40] != CAT.instance_id("wheel_lf")


def test_bench_writes_per_arch_and_per_stage_timings(tmp_path):
    from perception.bench import bench_perception

    cfg = PerceptionConfig(weights_dir=str(tmp_path / "none"))
    out = tmp_path / "bench.json"
    result = bench_perception(out, cfg, {"lite": 3}, camera_wh=(320, 240), warmup=1)
    saved = __import__("json").loads(out.read_text())
    assert saved["weights"] == "random" and saved["lite"]["weights"] == "random"
    lite = saved["lite"]
    assert lite["iterations"] == 3 and 0 < lite["median_ms"] <= lite["p90_ms"]
    assert {"car_segmenter", "part_segmenter", "keypoints", "flow", "fusion", "instances"} <= set(lite["stages"])
    assert saved["torch_threads"] == cfg.torch_threads and saved["camera_px"] == [320, 240]
    assert result["lite"]["networks"]["part_segmenter"]["parameters"] > 0


def test_bench_perception_command(tmp_path, capsys):
    from app.cli.cli import main

    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'none'}\n")
    out = tmp_path / "b.json"
    assert main(["bench", "perception", "--out", str(out), "--config", str(cfg), "--iterations", "1",
                 "--paper-iterations", "0"]) == 0
    assert "lite: median" in capsys.readouterr().out
    assert __import__("json").loads(out.read_text())["camera_px"] == [640, 480]
    assert main(["bench", "perception", "--out", str(out), "--iterations", "0", "--paper-iterations", "0"]) == 2
    assert "nothing to time" in capsys.readouterr().err
    cfg.write_text("torch_thread: 2\n")
    assert main(["bench", "perception", "--out", str(out), "--config", str(cfg)]) == 2
    assert "torch_thread: unknown key" in capsys.readouterr().err


def two_wheel_scene():
    """A side view: body and two wheel discs at u = 40 and 160 px; no keypoints yet."""
    cls = np.zeros((120, 200), np.uint8)
    cls[30:90, 20:180] = CAT.class_id("body")
    for u in (40, 160):
        cv2.circle(cls, (u, 85), 9, CAT.class_id("wheel"), -1)
    return cls, np.full((14, 2), np.nan), np.zeros(14)


def test_of_two_keypoints_on_one_wheel_the_surer_takes_it():
    """Seen from the left, the hidden right wheels' keypoints land on the left wheels, less sure."""
    cls, uv, conf = two_wheel_scene()
    for name, u, c in (("wheel_lf", 40, 0.95), ("wheel_rf", 41, 0.8), ("wheel_lb", 162, 0.85), ("wheel_rb", 160, 0.4)):
        uv[CAT.keypoint_id(name)], conf[CAT.keypoint_id(name)] = (u, 85), c
    res = InstanceResolver(CAT).resolve(cls, uv, conf)
    assert res.labels[85, 40] == CAT.instance_id("wheel_lf") and res.labels[85, 160] == CAT.instance_id("wheel_lb")
    blind = InstanceResolver(CAT, InstanceConfig(conf_cost_frac=0.0)).resolve(cls, uv, conf)
    assert blind.labels[85, 160] == CAT.instance_id("wheel_rb")  # distance alone picks the nearer, unsure one


def test_bench_on_a_labelled_set_with_the_shipped_weights_runs_every_stage(tmp_path):
    """The shipped lite weights see the car in rendered frames, so stage 2 and the keypoints are timed."""
    from perception.bench import bench_perception
    from perception.config import load_perception_config
    from sitl.datagen.dataset import synthesize

    config = load_perception_config()
    if not (config.weights_path() / "keypoints" / "best.pt").is_file():
        pytest.fail(f"no shipped weights under {config.weights_path()} (issue 4 ships them)")
    data = tmp_path / "set"
    synthesize(data, 3, seed=5, cars=["sedan"], size=(320, 240), progress=False, views_per_car=3)
    result = bench_perception(None, config, {"lite": 3}, camera_wh=(320, 240), warmup=1, data=data)
    lite = result["lite"]
    assert result["frames"] == str(data) and lite["weights"] == "trained"
    assert {"part_segmenter", "keypoints"} <= set(lite["stages"]), lite["stages"]


def test_a_keypoint_on_a_sibling_instance_loses_its_confidence():
    from perception.instances import sibling_doubt

    cls, uv, conf = two_wheel_scene()
    for name, u, c in (("wheel_lf", 40, 0.95), ("wheel_rf", 42, 0.8), ("wheel_lb", 160, 0.9), ("mirror_l", 60, 0.7)):
        uv[CAT.keypoint_id(name)], conf[CAT.keypoint_id(name)] = (u, 85 if "wheel" in name else 40), c
    resolver = InstanceResolver(CAT)
    res = resolver.resolve(cls, uv, conf)
    out = sibling_doubt(resolver, res.labels, uv, conf)
    assert out[CAT.keypoint_id("wheel_rf")] == 0.0  # on wheel_lf's pixels: a hidden wheel
    for name in ("wheel_lf", "wheel_lb", "mirror_l"):  # on their own part, or a part without siblings
        assert out[CAT.keypoint_id(name)] == conf[CAT.keypoint_id(name)]


def test_thin_parts_are_named_instances_and_the_shipped_config_lets_focus_windows_decide_mirrors(tmp_path):
    """The shipped config names the mirrors as thin parts but opens none: its focus windows take back
    what the car crop spilled (focus.own_part), the band the opening removed."""
    from perception.config import load_perception_config

    shipped = load_perception_config()
    assert shipped.instances.thin_parts == ("mirror_l", "mirror_r") and shipped.instances.thin_part_frac == 0.0
    assert shipped.focus.enabled and shipped.focus.own_part
    bad = dataclasses.replace(PerceptionConfig(), instances=InstanceConfig(thin_part_frac=0.4, thin_parts=("mirror_x",)))
    with pytest.raises(ValueError, match="instances.thin_parts.*mirror_x"):
        CnnPerception(bad, random_bundle("lite", CAT.keypoint_names, CAT.classes, seed=1), category=CAT)
