"""Perception datasets: the synthetic-set reader, training views, augmentation, PASCAL loaders."""

import json

import cv2
import numpy as np
import pytest
import scipy.io

from config import ConfigError
from config.category import car_category
from perception.datasets import (NO_AUGMENT, AugmentConfig, KeypointView, Sample, Stage1View, Stage2View,
                                 SyntheticSet, mirror_name, mirror_permutation, read_samples, split_by_car)
from perception.datasets.augment import photometric
from perception.datasets.views import FocusSampling
from perception.datasets.pascal import Pascal3DSet, PascalPartSet, load_mapping
from perception.models.common import CropBox
from perception.models.hourglass import decode_heatmaps

FLIP_ONLY = AugmentConfig(flip_p=1.0, scale_range=(1.0, 1.0), rotation_deg=0.0, shift_frac=0.0, brightness=0.0,
                          contrast=0.0, saturation=0.0, hue_deg=0.0, blur_p=0.0, noise_p=0.0, jpeg_p=0.0)


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    from sitl.datagen.dataset import synthesize

    out = tmp_path_factory.mktemp("synth") / "set"
    synthesize(out, 12, seed=5, size=(160, 120), progress=False, views_per_car=4)
    return out


# --- the synthetic set ----------------------------------------------------------------------


def test_reader_agrees_with_the_writer_side_reader(synth_set):
    from sitl.datagen.dataset import read_samples as sitl_read_samples

    ds = SyntheticSet(synth_set)
    assert ds.records == sitl_read_samples(synth_set)
    s = ds[3]
    rec = ds.record(3)
    assert s.image_rgb.shape == (120, 160, 3) and s.image_rgb.dtype == np.uint8
    assert s.instance_labels.shape == (120, 160)
    assert s.keypoints_px.shape == (14, 2) and s.keypoints_visible.tolist() == rec["keypoints"]["visible"]
    assert s.car == rec["car"]["name"]
    for name, count in rec["visible_parts"].items():
        assert int((s.instance_labels == ds.category.instance_id(name)).sum()) == count
    assert ds.category.keypoint_names == car_category().keypoint_names


def test_a_set_carries_the_whole_category_small_parts_and_faces_included(synth_set):
    """Inference opens focus windows only on the category's small parts: a set read without them scored,
    in eval-perception, a perception without windows (every set written 2026-12-20 to 12-21)."""
    from perception.datasets import category_of

    shipped = car_category()
    assert SyntheticSet(synth_set).category == shipped and shipped.small_parts and shipped.faces
    info = json.loads((synth_set / "dataset.json").read_text())
    old = {**info, "category": {k: v for k, v in info["category"].items() if k not in ("faces", "small_parts")}}
    assert category_of(old).small_parts == shipped.small_parts and category_of(old).faces == shipped.faces
    other = {**old, "category": {**old["category"], "keypoints": old["category"]["keypoints"][:-1]}}
    assert category_of(other).small_parts == ()  # another category: nothing borrowed from the car's


def test_a_last_line_cut_by_a_crash_is_ignored_and_bad_folders_are_named(tmp_path, synth_set):
    text = (synth_set / "samples.jsonl").read_text()
    (tmp_path / "samples.jsonl").write_text(text + '{"index": 12, "ima')
    assert len(read_samples(tmp_path)) == 12
    with pytest.raises(ValueError, match="no dataset.json"):
        SyntheticSet(tmp_path)
    info = json.loads((synth_set / "dataset.json").read_text())
    (tmp_path / "dataset.json").write_text(json.dumps({**info, "format_version": 7}))
    with pytest.raises(ValueError, match="format_version"):
        SyntheticSet(tmp_path)


def test_split_holds_out_whole_cars_and_always_leaves_training_samples():
    cars = ["a"] * 4 + ["b"] * 4 + ["c"] * 4 + ["d"] * 4
    train, val = split_by_car(cars, 0.25, seed=0)
    held = {cars[i] for i in val}
    assert len(held) == 1 and not held & {cars[i] for i in train}
    assert sorted(train + val) == list(range(16))
    assert split_by_car(cars, 0.25, seed=0) == (train, val)
    train, val = split_by_car(["x"] * 5, 0.5, seed=1)  # one car: single samples are held out
    assert len(val) == 2 and len(train) == 3
    assert split_by_car(["x"], 0.5, seed=1) == ([0], [])


# --- left/right -----------------------------------------------------------------------------


def test_mirror_names_of_the_car_category():
    assert mirror_name("wheel_lf") == "wheel_rf" and mirror_name("wheel_rb") == "wheel_lb"
    assert mirror_name("mirror_left") == "mirror_right" and mirror_name("windshield_ul") == "windshield_ur"
    assert mirror_name("body") == "body" and mirror_name("headlight_l") == "headlight_r"
    cat = car_category()
    perm = mirror_permutation(cat.instance_names)
    assert cat.instance_names[perm[cat.instance_id("mirror_l")]] == "mirror_r"
    assert np.array_equal(perm[perm], np.arange(len(perm)))  # an involution
    kperm = mirror_permutation(cat.keypoint_names)
    assert [cat.keypoint_names[i] for i in kperm[:4]] == ["wheel_rf", "wheel_lf", "wheel_rb", "wheel_lb"]


class _OneCar:
    """A one-sample source: the car's left mirror on the left half of its box, its keypoint on it."""

    category = car_category()

    def __init__(self):
        img = np.zeros((60, 80, 3), np.uint8)
        img[:, :, 0] = np.arange(80, dtype=np.uint8)[None, :] * 3  # a horizontal ramp
        labels = np.zeros((60, 80), np.uint8)
        labels[20:40, 20:60] = self.category.instance_id("body")
        labels[20:40, 20:40] = self.category.instance_id("mirror_l")
        kp = np.full((14, 2), np.nan)
        kp[self.category.keypoint_id("mirror_l")] = (29.5, 29.5)
        kp[self.category.keypoint_id("wheel_lf")] = (50.0, 30.0)
        vis = np.zeros(14, bool)
        vis[[self.category.keypoint_id("mirror_l"), self.category.keypoint_id("wheel_lf")]] = True
        self.sample = Sample(0, img, labels, kp, vis, (20.0, 20.0, 60.0, 40.0), "one")

    def __len__(self):
        return 1

    def __getitem__(self, i):
        return self.sample

    def record(self, i):
        return {"bbox_px": list(self.sample.bbox_px)}


def test_a_flip_mirrors_the_crop_and_swaps_left_and_right_labels_and_keypoints():
    src, cat = _OneCar(), car_category()
    plain, flipped = Stage2View(src, 64, NO_AUGMENT)[0], Stage2View(src, 64, FLIP_ONLY)[0]
    assert np.abs(flipped["image"].astype(int) - plain["image"][:, ::-1].astype(int)).max() <= 1
    swap = mirror_permutation(cat.classes)
    assert np.mean(flipped["target"] == swap[plain["target"][:, ::-1]]) > 0.99
    assert (plain["target"] == cat.class_id("mirror_left")).sum() > 50
    assert (flipped["target"] == cat.class_id("mirror_left")).sum() == 0  # now the right mirror
    kp0, kp1 = KeypointView(src, 64, NO_AUGMENT)[0], KeypointView(src, 64, FLIP_ONLY)[0]
    i_l, i_r = cat.keypoint_id("mirror_l"), cat.keypoint_id("mirror_r")
    assert kp1["visible"][i_r] and not kp1["visible"][i_l]
    assert kp1["keypoints"][i_r] == pytest.approx([63 - kp0["keypoints"][i_l][0], kp0["keypoints"][i_l][1]])
    u, v = np.rint(kp1["keypoints"][i_r]).astype(int)
    assert flipped["target"][v, u] == cat.class_id("mirror_right")  # the swapped keypoint lies on its part


def test_focus_windows_centre_on_a_visible_small_part_of_a_large_car_else_the_car_crop():
    src, cat = _OneCar(), car_category()
    i_ml, i_mr = cat.keypoint_id("mirror_l"), cat.keypoint_id("mirror_r")
    plain = Stage2View(src, 64, NO_AUGMENT)[0]["target"]
    window = Stage2View(src, 64, NO_AUGMENT, focus=FocusSampling(1.0, (i_ml,), side_frac=0.2))[0]["target"]
    # a 16 px window centred on mirror_l (29.5, 29.5) lies inside the 20 px mirror; the car crop does not
    assert np.mean(window == cat.class_id("mirror_left")) > 0.95
    assert np.mean(plain == cat.class_id("mirror_left")) < 0.3
    for focus in (FocusSampling(0.0, (i_ml,), 0.2),  # never
                  FocusSampling(1.0, (i_ml,), 0.35),  # car square 48 px < 2 windows of 28 px
                  FocusSampling(1.0, (i_mr,), 0.2)):  # mirror_r is not visible
        assert np.array_equal(Stage2View(src, 64, NO_AUGMENT, focus=focus)[0]["target"], plain), focus
    with pytest.raises(ValueError, match="--focus-keypoints"):
        FocusSampling(0.5, ())
    with pytest.raises(ValueError, match="--focus-fraction"):
        FocusSampling(1.5, (i_ml,))


def test_focus_windows_move_off_the_keypoint_as_inference_estimates_it():
    """A window trained only centred on the true keypoint teaches the net that the part is in the middle."""
    src, cat = _OneCar(), car_category()
    i_ml = cat.keypoint_id("mirror_l")
    sample = src[0]
    car = CropBox(0.0, 0.0, 64.0)
    u, v = sample.keypoints_px[i_ml]
    rng = np.random.default_rng(0)
    centred = FocusSampling(1.0, (i_ml,), 0.2).window(rng, sample, car)
    assert (centred.x0_px + centred.side_px / 2, centred.y0_px + centred.side_px / 2) == pytest.approx((u, v))
    jittered = FocusSampling(1.0, (i_ml,), 0.2, centre_jitter_frac=0.12)
    offsets = np.array([[b.x0_px + b.side_px / 2 - u, b.y0_px + b.side_px / 2 - v]
                        for b in (jittered.window(rng, sample, car) for _ in range(400))])
    sigma = 0.12 * 0.2 * sample.image_rgb.shape[1]
    assert np.std(offsets, axis=0) == pytest.approx([sigma, sigma], rel=0.2)
    assert np.abs(offsets).max() <= 2.5 * sigma + 1e-9
    with pytest.raises(ValueError, match="--focus-jitter"):
        FocusSampling(1.0, (i_ml,), centre_jitter_frac=0.5)


def test_focus_training_options_are_checked_and_name_the_option(tmp_path):
    from perception.train.config import TrainConfig
    from perception.train.data import focus_sampling

    with pytest.raises(ValueError, match="--focus-fraction: focus windows are stage 2's"):
        TrainConfig(kind="keypoints", arch="lite", data=tmp_path, out=tmp_path, focus_fraction=0.5)
    cfg = TrainConfig(kind="segmentation", arch="lite", data=tmp_path, out=tmp_path, focus_fraction=0.5,
                      focus_keypoints=("mirror_l", "spoiler"))
    with pytest.raises(ValueError, match=r"--focus-keypoints: unknown keypoint\(s\) \['spoiler'\]"):
        focus_sampling(cfg, car_category())
    cfg = TrainConfig(kind="segmentation", arch="lite", data=tmp_path, out=tmp_path, focus_fraction=0.5)
    f = focus_sampling(cfg, car_category())
    assert f.fraction == 0.5 and len(f.keypoint_ids) == 6 and f.side_frac == 0.3


def test_keypoint_heatmaps_peak_at_the_keypoints_with_weights_and_the_pck_box():
    src = _OneCar()
    item = KeypointView(src, 64, NO_AUGMENT)[0]
    assert item["heatmaps"].shape == (14, 16, 16) and item["weights"].tolist() == [1.0] * 14
    uv, conf = decode_heatmaps(item["heatmaps"])
    for k in np.flatnonzero(item["visible"]):
        assert np.linalg.norm(uv[k] - item["keypoints"][k]) < 0.5 and conf[k] > 0.75  # sampled peak: >= e^-0.25
    assert item["heatmaps"][~item["visible"]].max() == 0.0
    assert item["box_size_px"] == pytest.approx(64 / 1.2)  # the box's longer side, padded by 10 % each side
    heavy = KeypointView(src, 64, NO_AUGMENT, invisible_weight=0.25)[0]
    assert sorted(set(heavy["weights"].tolist())) == [0.25, 1.0]


def test_views_are_seeded_per_sample_and_epoch(synth_set):
    ds = SyntheticSet(synth_set)
    view = Stage2View(ds, 64, AugmentConfig(), seed=3)
    a, b = view[2], view[2]
    assert np.array_equal(a["image"], b["image"]) and np.array_equal(a["target"], b["target"])
    view.set_epoch(1)
    assert not np.array_equal(view[2]["image"], a["image"])
    assert not np.array_equal(Stage2View(ds, 64, AugmentConfig(), seed=4)[2]["image"], a["image"])


def test_stage1_targets_are_the_car_mask_at_the_stage1_size(synth_set):
    ds = SyntheticSet(synth_set)
    view = Stage1View(ds, (80, 60), NO_AUGMENT)
    item, s = view[1], ds[1]
    assert item["image"].shape == (60, 80, 3) and item["target"].shape == (60, 80)
    assert set(np.unique(item["target"])) <= {0, 1}
    assert item["target"].mean() == pytest.approx((s.instance_labels > 0).mean(), abs=0.02)
    parts = Stage1View(ds, (80, 60), NO_AUGMENT, classes="parts")[1]["target"]
    assert parts.max() < len(ds.category.classes) and np.array_equal(parts > 0, item["target"] > 0)
    with pytest.raises(ValueError, match="stage-1 classes"):
        Stage1View(ds, (80, 60), classes="wheels")


def test_photometric_changes_are_seeded_and_none_is_the_identity():
    img = (np.random.default_rng(0).random((40, 50, 3)) * 255).astype(np.uint8)
    assert np.array_equal(photometric(img, np.random.default_rng(1), NO_AUGMENT), img)
    for cfg in (AugmentConfig(brightness=0.5, contrast=0, saturation=0, hue_deg=0, blur_p=0, noise_p=0, jpeg_p=0),
                AugmentConfig(brightness=0, contrast=0, saturation=0, hue_deg=0, blur_p=1, noise_p=0, jpeg_p=0),
                AugmentConfig(brightness=0, contrast=0, saturation=0, hue_deg=0, blur_p=0, noise_p=1, jpeg_p=0),
                AugmentConfig(brightness=0, contrast=0, saturation=0, hue_deg=0, blur_p=0, noise_p=0, jpeg_p=1),
                AugmentConfig(brightness=0, contrast=0, saturation=0.5, hue_deg=20, blur_p=0, noise_p=0, jpeg_p=0)):
        out = photometric(img, np.random.default_rng(2), cfg)
        assert out.shape == img.shape and out.dtype == np.uint8 and not np.array_equal(out, img)
        assert np.array_equal(out, photometric(img, np.random.default_rng(2), cfg))


# --- PASCAL-Part and PASCAL3D+ fixtures ------------------------------------------------------


def _struct_array(rows: list[dict], fields: list[str]) -> np.ndarray:
    arr = np.zeros((1, len(rows)), dtype=[(f, "O") for f in fields])
    for j, row in enumerate(rows):
        for f in fields:
            arr[0, j][f] = row[f]
    return arr


def _write_jpg(path, h, w):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((h, w, 3), 128, np.uint8))


def _pascal_part(root, part_names=("window_1", "leftmirror", "wheel_2", "frontside")):
    h, w = 30, 40
    car = np.zeros((h, w), np.uint8)
    car[5:25, 5:35] = 1
    masks = {}
    for j, name in enumerate(part_names):
        m = np.zeros((h, w), np.uint8)
        m[5 + 5 * j:10 + 5 * j, 5:15] = 1
        masks[name] = m
    parts = _struct_array([{"part_name": n, "mask": m} for n, m in masks.items()], ["part_name", "mask"])
    person = np.zeros((h, w), np.uint8)
    person[0:3, 0:3] = 1
    objects = _struct_array([{"class": "car", "class_ind": 7, "mask": car, "parts": parts},
                             {"class": "person", "class_ind": 15, "mask": person, "parts": np.zeros((0, 0))}],
                            ["class", "class_ind", "mask", "parts"])
    (root / "Annotations_Part").mkdir(parents=True)
    scipy.io.savemat(root / "Annotations_Part" / "2008_000001.mat", {"anno": {"imname": "2008_000001",
                                                                              "objects": objects}})
    _write_jpg(root / "JPEGImages" / "2008_000001.jpg", h, w)


def test_pascal_part_masks_map_to_our_classes(tmp_path):
    _pascal_part(tmp_path)
    ds = PascalPartSet(tmp_path)
    cat = ds.category
    assert len(ds) == 1 and ds.record(0)["bbox_px"] == (5.0, 5.0, 35.0, 25.0)  # the person is not a car
    s = ds[0]
    assert s.instance_labels[7, 7] == cat.class_id("window")
    assert s.instance_labels[12, 7] == cat.class_id("mirror_left")
    assert s.instance_labels[17, 7] == cat.class_id("wheel")
    assert s.instance_labels[22, 7] == cat.class_id("body")  # frontside
    assert s.instance_labels[20, 30] == cat.class_id("body")  # covered by no part
    assert s.instance_labels[1, 1] == 0  # the person
    item = Stage2View(ds, 32, FLIP_ONLY)[0]  # class-level labels flip left/right too
    assert (item["target"] == cat.class_id("mirror_right")).sum() > 0
    assert (item["target"] == cat.class_id("mirror_left")).sum() == 0


def test_pascal_part_unknown_part_names_and_bad_mappings_are_named(tmp_path):
    _pascal_part(tmp_path, part_names=("window_1", "antenna"))
    with pytest.raises(ValueError, match="2008_000001.mat: part 'antenna' matches no pattern"):
        PascalPartSet(tmp_path)[0]
    bad = tmp_path / "map.yaml"
    bad.write_text("pascal_part: {object_class: car, parts: {wheel_*: tyre}}\n"
                   "pascal3d: {object_class: car, keypoints: {}}\n")
    with pytest.raises(ConfigError, match=r"map.yaml: pascal_part.parts.wheel_\*: unknown class 'tyre'"):
        load_mapping(bad)
    with pytest.raises(ValueError, match="no .mat files"):
        PascalPartSet(tmp_path / "nowhere")


def _anchor(loc, status):
    return {"location": np.array(loc, float), "status": status}


def test_pascal3d_keypoints_map_to_ours_with_visibility(tmp_path):
    anchors = {"left_front_wheel": _anchor([11, 21], 1), "right_front_wheel": _anchor([31, 22], 2),
               "upper_left_windshield": _anchor([], 0), "left_back_trunk": _anchor([5, 6], 1)}
    viewpoint = {"azimuth": 30.0, "elevation": 10.0, "distance": 5.0}
    objects = _struct_array([{"class": "car", "bbox": np.array([3, 4, 38, 28], float), "viewpoint": viewpoint,
                              "anchors": anchors, "difficult": 0},
                             {"class": "car", "bbox": np.array([1, 1, 5, 5], float), "viewpoint": viewpoint,
                              "anchors": anchors, "difficult": 1}], ["class", "bbox", "viewpoint", "anchors",
                                                                     "difficult"])
    folder = tmp_path / "Annotations" / "car_pascal"
    folder.mkdir(parents=True)
    scipy.io.savemat(folder / "2008_000002.mat", {"record": {"filename": "2008_000002.jpg", "objects": objects}})
    _write_jpg(tmp_path / "Images" / "car_pascal" / "2008_000002.jpg", 30, 40)
    ds = Pascal3DSet(tmp_path)
    assert len(ds) == 1  # the difficult one is skipped
    cat = ds.category
    s = ds[0]
    assert s.bbox_px == (2.0, 3.0, 38.0, 28.0)
    assert s.keypoints_px[cat.keypoint_id("wheel_lf")] == pytest.approx([10.0, 20.0])
    vis = dict(zip(cat.keypoint_names, s.keypoints_visible))
    assert vis["wheel_lf"] and vis["taillight_l"] and not vis["wheel_rf"]  # status 2: self-occluded
    assert not vis["windshield_ul"] and np.isnan(s.keypoints_px[cat.keypoint_id("windshield_ul")]).all()
    assert not vis["mirror_l"] and not vis["mirror_r"]  # PASCAL3D+ has no mirrors
    assert ds.record(0)["viewpoint"] == {"azimuth": 30.0, "elevation": 10.0, "distance": 5.0}
    item = KeypointView(ds, 32, NO_AUGMENT)[0]
    assert item["visible"].sum() == 2 and item["heatmaps"].shape == (14, 8, 8)


def test_a_synthetic_set_and_pascal_part_train_together(tmp_path, synth_set):
    from perception.datasets.views import ConcatView

    _pascal_part(tmp_path)
    synth, pascal = Stage2View(SyntheticSet(synth_set), 32, stream=0), Stage2View(PascalPartSet(tmp_path), 32,
                                                                                     stream=1)
    both = ConcatView([synth, pascal])
    assert len(both) == len(synth) + 1 and both.class_names == car_category().classes
    assert np.array_equal(both[len(synth)]["target"], pascal[0]["target"])
    assert np.array_equal(both[0]["image"], synth[0]["image"])
    with pytest.raises(IndexError):
        both[len(both)]
    with pytest.raises(ValueError, match="names differ"):
        ConcatView([synth, KeypointView(SyntheticSet(synth_set), 32)])


def test_unaugmented_views_see_what_inference_feeds_the_networks(synth_set):
    from perception.models.common import crop_image, resize_frame, square_box

    ds = SyntheticSet(synth_set)
    i = next(j for j in range(len(ds)) if ds.record(j)["bbox_px"])
    s = ds[i]
    frame = Stage1View(ds, (80, 60), NO_AUGMENT)[i]["image"]  # a 2x shrink: the area filter, as resize_frame
    assert np.abs(frame.astype(int) - resize_frame(s.image_rgb, (80, 60)).astype(int)).mean() < 1.0
    view = Stage2View(ds, 24, NO_AUGMENT)
    crop = view[view.positions.index(i)]["image"]
    ref = crop_image(s.image_rgb, square_box(s.bbox_px, 0.1), 24)
    assert np.array_equal(crop, ref)  # the very crop inference cuts


@pytest.mark.parametrize("seed", range(6))
def test_keypoints_stay_on_their_parts_under_random_zoom_shift_rotation_and_flip(seed):
    src, cat = _OneCar(), car_category()
    aug = AugmentConfig(flip_p=0.5, scale_range=(0.8, 1.2), rotation_deg=15.0, shift_frac=0.1)
    seg, kps = Stage2View(src, 64, aug, seed=seed)[0], KeypointView(src, 64, aug, seed=seed)[0]
    on_mirror = [k for k in ("mirror_l", "mirror_r") if kps["visible"][cat.keypoint_id(k)]]
    assert len(on_mirror) == 1
    u, v = np.rint(kps["keypoints"][cat.keypoint_id(on_mirror[0])]).astype(int)
    want = "mirror_left" if on_mirror[0] == "mirror_l" else "mirror_right"
    assert seg["target"][v, u] == cat.class_id(want)
