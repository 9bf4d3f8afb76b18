"""The CNN's mask-area calibration: measured by eval-perception, carried by the detections, used by Part-IBVS."""

from __future__ import annotations

import numpy as np
import pytest

from config.category import car_category
from config.loader import ConfigError, from_dict
from perception.cnn import class_area_ratios
from perception.config import PerceptionConfig
from perception.metrics import matched_area_ratios
from perception.types import Detections


def test_the_area_ratio_of_a_found_part_is_its_predicted_over_labelled_pixels():
    truth = np.zeros((100, 100), np.uint8)
    truth[10:30, 10:30] = 1  # 400 px, found at 3/4 of its size
    truth[50:60, 50:60] = 2  # 100 px, predicted elsewhere: not found
    truth[90, 90] = 3  # 1 px: too small to count
    pred = np.zeros_like(truth)
    pred[10:25, 10:30] = 1
    pred[0:10, 0:10] = 2
    pred[90, 90] = 3
    assert matched_area_ratios(truth, pred, 4) == {1: 0.75}
    assert matched_area_ratios(truth, pred, 4, min_iou=0.8) == {}


def test_a_part_kind_stands_for_its_sided_classes_and_unknown_names_are_refused():
    classes = car_category().classes
    assert class_area_ratios({"mirror": 0.6, "headlight": 0.9}, classes) == {
        "mirror_left": 0.6, "mirror_right": 0.6, "headlight": 0.9}
    with pytest.raises(ValueError, match="area_ratio.bumper: not a class or part kind"):
        class_area_ratios({"bumper": 0.9}, classes)
    with pytest.raises(ConfigError, match="area_ratio.headlight"):
        from_dict(PerceptionConfig, {"area_ratio": {"headlight": 9.0}}, source="perception.yaml")


def test_part_ibvs_aims_at_the_calibrated_area():
    from mission_bench import CAMERA, Bench

    b = Bench()
    b.run_to_state("PART_IBVS")
    m = b.mission
    spec = next(p for s in m.plan.sides for p in s.parts if p.name == m.part)
    cls = m.plan.category.instances[m.plan.category.instance_id(m.part)].class_name
    det = Detections(1, 0.0, (CAMERA.width_px, CAMERA.height_px), np.zeros((CAMERA.height_px, CAMERA.width_px),
                     np.uint8), np.zeros((14, 2)), np.zeros(14), area_ratio={cls: 0.8})
    assert m._part_target(det).area_pct == pytest.approx(0.8 * spec.area_pct)
    assert m._part_target(None).area_pct == spec.area_pct
    other = Detections(1, 0.0, det.image_size, det.instance_labels, det.keypoints_px, det.keypoint_conf,
                       area_ratio={"no_such_class": 0.5})
    assert m._part_target(other).area_pct == spec.area_pct


def test_the_bench_converges_where_the_calibrated_target_says(monkeypatch):
    """With a perception that reports ratio 0.8, the mission captures when the mask is 0.8 A*."""
    from mission_bench import Bench

    b = Bench()
    real = b.observation

    def calibrated():
        obs = real()
        if obs.detections is not None:
            d = obs.detections
            obs = type(obs)(obs.time_s, obs.pose, Detections(d.frame_index, d.stamp_s, d.image_size,
                            d.instance_labels, d.keypoints_px, d.keypoint_conf, area_ratio={"wheel": 0.8,
                                                                                            "headlight": 0.8}),
                            obs.pose_at_capture, obs.vehicle)
        return obs

    b.observation = calibrated
    b.run_to_state("PART_IBVS")
    part = b.mission.part
    spec = next(p for s in b.mission.plan.sides for p in s.parts if p.name == part)
    b.part_area_pct = spec.area_pct  # the mask at the plan's A*: 25 % above the calibrated target
    with pytest.raises(AssertionError):
        b.run_until(lambda o: o.state == "CAPTURE", max_s=8.0)
    b.part_area_pct = 0.8 * spec.area_pct
    b.run_until(lambda o: o.state == "CAPTURE", max_s=20.0)
