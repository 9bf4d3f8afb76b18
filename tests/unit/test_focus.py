"""perception/focus.py: stage 2 at full resolution around small parts when the car crop shrinks them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from config.category import car_category
from perception.cnn import CnnPerception
from perception.config import PerceptionConfig
from perception.focus import FocusConfig, FocusPlanner
from perception.models.bundle import Network, NetworkBundle
from perception.models.common import CropBox
from perception.models.hourglass import heatmap_targets
from cnn_doubles import CLASS_RGB, GREY, ColourSegmenter, _NotGrey, _rgb, iou

CAT = car_category()
W, H = 640, 480
MIRROR = (300, 200, 307, 206)  # x0, y0, x1, y1 of the left mirror: 7 x 6 px on a frame-filling car


def close_car() -> tuple[np.ndarray, np.ndarray]:
    """A car filling the frame (the crop shrinks it ~4.6x for a 160 px stage 2) with a small left mirror."""
    img = np.full((H, W, 3), GREY, np.uint8)
    lab = np.zeros((H, W), np.uint8)
    img[100:470, 10:630] = CLASS_RGB["body"]
    lab[100:470, 10:630] = CAT.instance_id("body")
    x0, y0, x1, y1 = MIRROR
    img[y0:y1, x0:x1] = CLASS_RGB["mirror_left"]
    lab[y0:y1, x0:x1] = CAT.instance_id("mirror_l")
    return img, lab


class YellowKeypoint(nn.Module):
    """mirror_l's heatmap peak at the centroid of the yellowish pixels of the crop (it sees blends too)."""

    def forward(self, x):
        rgb = _rgb(x)[0]
        size = x.shape[-1]
        m = ((rgb[0] > 150) & (rgb[1] - rgb[2] > 40)).float()  # yellow, or yellow blended with red
        uv, vis = np.zeros((len(CAT.keypoints), 2)), np.zeros(len(CAT.keypoints), bool)
        if m.sum() > 0:
            ys, xs = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
            k = CAT.keypoint_id("mirror_l")
            uv[k], vis[k] = [(xs * m).sum() / m.sum(), (ys * m).sum() / m.sum()], True
        return [torch.from_numpy(heatmap_targets(uv, vis, size))[None]]


def bundle() -> NetworkBundle:
    parts = [GREY] + [CLASS_RGB.get(c, (255, 0, 255)) for c in CAT.classes[1:]]
    return NetworkBundle(Network(YellowKeypoint(), CAT.keypoint_names, (128, 128), 0.1),
                         Network(_NotGrey(), ("background", "car"), (160, 120)),
                         Network(ColourSegmenter(parts), CAT.classes, (160, 160), 0.1), "lite", "trained")


@pytest.mark.parametrize("grid", [(640, 480), (320, 240)])
def test_a_window_at_full_resolution_recovers_a_mirror_the_shrunk_crop_blurs_away(grid):
    from perception.config import FusionConfig
    img, truth = close_car()
    mirror = truth == CAT.instance_id("mirror_l")
    scores = {}
    for on in (False, True):
        cfg = PerceptionConfig(fusion=FusionConfig(size_px=grid), focus=FocusConfig(enabled=on, window_px=160))
        d = CnnPerception(cfg, bundle(), CAT, fusion=False).process(img, 0.0, 0)
        assert d.keypoint_conf[CAT.keypoint_id("mirror_l")] > 0.5
        scores[on] = iou(d.instance_labels == CAT.instance_id("mirror_l"), mirror)
        body = d.instance_labels == CAT.instance_id("body")
        assert iou(body, truth == CAT.instance_id("body")) > 0.97  # the window adds the mirror, nothing else
    assert scores[True] > 0.6 and scores[True] > scores[False] + 0.2, scores


def test_a_focus_network_runs_the_windows_and_stage_2_keeps_the_car_crop():
    import dataclasses

    img, truth = close_car()
    mirror = truth == CAT.instance_id("mirror_l")
    colours = [GREY] + [CLASS_RGB.get(c, (255, 0, 255)) for c in CAT.classes[1:]]
    blind = list(colours)
    blind[CAT.class_id("mirror_left")] = (0, 255, 255)  # a stage 2 that never sees the mirror
    base = bundle()
    blind_parts = Network(ColourSegmenter(blind), CAT.classes, (160, 160), 0.1)
    cfg = PerceptionConfig(focus=FocusConfig(enabled=True, window_px=160))
    scores = {}
    for name, focus in (("stage 2 only", None), ("focus net", Network(ColourSegmenter(colours), CAT.classes,
                                                                     (96, 96), 0.1))):
        b = dataclasses.replace(base, parts=blind_parts, focus=focus)
        d = CnnPerception(cfg, b, CAT, fusion=False).process(img, 0.0, 0)
        scores[name] = iou(d.instance_labels == CAT.instance_id("mirror_l"), mirror)
        assert iou(d.instance_labels == CAT.instance_id("body"), truth == CAT.instance_id("body")) > 0.97
    assert scores["stage 2 only"] < 0.1 and scores["focus net"] > 0.6, scores


class Spilling(nn.Module):
    """A stage 2 that over-covers the mirror: its mirror_left logit spread 4 crop pixels every way (a
    low-resolution crop spilling a body-coloured mirror into the door)."""

    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner, self.k = inner, CAT.class_id("mirror_left")

    def forward(self, x):
        out = self.inner(x).clone()
        out[:, self.k] = torch.nn.functional.max_pool2d(out[:, self.k:self.k + 1], 9, 1, 4)[:, 0]
        return out


@pytest.mark.parametrize("own", [True, False])
def test_a_window_also_takes_back_the_part_the_car_crop_spilled(own):
    """``focus.own_part``: where the car crop says mirror and the window does not, the window decides;
    without it the mask is the union of the two and keeps the crop's spill."""
    import dataclasses

    img, truth = close_car()
    img[190:214, 290:320] = CLASS_RGB["mirror_left"]  # a 30 x 24 px mirror: the car crop sees it
    truth[190:214, 290:320] = CAT.instance_id("mirror_l")
    mirror = truth == CAT.instance_id("mirror_l")
    colours = [GREY] + [CLASS_RGB.get(c, (255, 0, 255)) for c in CAT.classes[1:]]
    b = dataclasses.replace(bundle(), parts=Network(Spilling(ColourSegmenter(colours)), CAT.classes, (160, 160), 0.1),
                            focus=Network(ColourSegmenter(colours), CAT.classes, (96, 96), 0.1))
    cfg = PerceptionConfig(focus=FocusConfig(enabled=True, window_px=160, own_part=own))
    d = CnnPerception(cfg, b, CAT, fusion=False).process(img, 0.0, 0)
    found = d.instance_labels == CAT.instance_id("mirror_l")
    if own:
        assert iou(found, mirror) > 0.8, iou(found, mirror)
    else:
        assert found.sum() > 1.5 * mirror.sum() and iou(found, mirror) < 0.7  # the crop's spill stays


def test_the_focus_network_loads_from_its_folder_when_there_is_one(tmp_path):
    from perception.models.bundle import load_bundle
    from perception.train.config import TrainConfig
    from perception.train.loop import train
    from sitl.datagen.dataset import synthesize

    data = tmp_path / "set"
    synthesize(data, 4, seed=2, size=(160, 120), progress=False, views_per_car=2)
    for sub, kind, stage, size in (("keypoints", "keypoints", 2, (32, 32)), ("segmentation-stage1", "segmentation",
                                   1, (40, 30)), ("segmentation-stage2", "segmentation", 2, (32, 32))):
        train(TrainConfig(kind=kind, arch="lite", data=data, out=tmp_path / "w" / sub, stage=stage, epochs=1,
                          batch=2, threads=1, input_size=size, progress=False, val_fraction=0.5,
                          max_steps_per_epoch=1))
    assert load_bundle(tmp_path / "w", "lite").focus is None
    (tmp_path / "w" / "segmentation-focus").mkdir()
    (tmp_path / "w" / "segmentation-focus" / "best.pt").write_bytes(
        (tmp_path / "w" / "segmentation-stage2" / "best.pt").read_bytes())
    b = load_bundle(tmp_path / "w", "lite")
    assert b.focus is not None and b.focus.source.endswith("segmentation-focus/best.pt")
    (tmp_path / "w" / "segmentation-focus" / "best.pt").write_bytes(
        (tmp_path / "w" / "segmentation-stage1" / "best.pt").read_bytes())
    with pytest.raises(ValueError, match="segmentation-focus/best.pt: holds a lite segmentation network of stage 1"):
        load_bundle(tmp_path / "w", "lite")


def planner(**kw) -> FocusPlanner:
    return FocusPlanner(CAT, FocusConfig(**kw))


def keypoints(**named) -> tuple[np.ndarray, np.ndarray]:
    uv, conf = np.full((len(CAT.keypoints), 2), np.nan), np.zeros(len(CAT.keypoints))
    for name, (u, v, c) in named.items():
        uv[CAT.keypoint_id(name)], conf[CAT.keypoint_id(name)] = (u, v), c
    return uv, conf


BIG_CROP, SMALL_CROP = CropBox(0, -80, 640), CropBox(200, 100, 300)


def test_windows_go_to_the_most_confident_small_parts_only_when_the_crop_shrinks_the_frame():
    uv, conf = keypoints(mirror_l=(100, 200, 0.7), headlight_l=(500, 300, 0.9), taillight_r=(300, 100, 0.6),
                         wheel_lf=(50, 400, 1.0), mirror_r=(400, 200, 0.3))
    got = planner(max_windows=2, window_px=100).windows(uv, conf, BIG_CROP, 192, (W, H))
    assert [CAT.keypoint_names[k] for _, k in got] == ["headlight_l", "mirror_l"]  # wheels are not small parts
    box = got[0][0]
    assert (box.x0_px, box.y0_px, box.side_px) == (450, 250, 100)
    assert planner().windows(uv, conf, SMALL_CROP, 192, (W, H)) == []  # 300 px < 2 x 192
    assert planner(enabled=False).windows(uv, conf, BIG_CROP, 192, (W, H)) == []


def test_a_keypoint_inside_an_earlier_window_or_outside_the_frame_gets_none():
    uv, conf = keypoints(headlight_l=(300, 300, 0.9), headlight_r=(320, 310, 0.8), mirror_l=(700, 100, 0.8))
    got = planner(max_windows=3, window_px=192).windows(uv, conf, BIG_CROP, 192, (W, H))
    assert [CAT.keypoint_names[k] for _, k in got] == ["headlight_l"]


def test_twin_classes_fold_to_the_side_of_the_keypoint():
    p = planner()
    c = len(CAT.classes)
    log_p = np.log(np.full((c, 2, 2), 1.0 / c, np.float32))
    left, right = CAT.classes.index("mirror_left"), CAT.classes.index("mirror_right")
    folded, keep = p.fold_twins(log_p, CAT.keypoint_id("mirror_r"), np.log(1e-4))
    assert keep == right
    assert np.allclose(np.exp(folded[right]), 2.0 / c) and np.allclose(np.exp(folded[left]), 1e-4)
    same, keep = p.fold_twins(log_p, CAT.keypoint_id("headlight_l"), np.log(1e-4))
    assert same is log_p and CAT.classes[keep] == "headlight"


def test_an_unknown_keypoint_name_is_refused():
    with pytest.raises(ValueError, match="focus.keypoints.*spoiler"):
        planner(keypoints=("mirror_l", "spoiler"))
