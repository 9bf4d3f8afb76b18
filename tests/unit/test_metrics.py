"""Perception metrics (sec. 7.1.6, 8.1) against hand-computed cases."""

import numpy as np
import pytest

from perception.metrics import (KeypointScore, SegmentationScore, confusion_matrix, mean_iou, per_class_iou,
                                pck, pck_counts, pixel_accuracy)


def test_confusion_matrix_counts_truth_rows_and_prediction_columns():
    truth = np.array([[0, 0, 1], [1, 2, 2]])
    pred = np.array([[0, 1, 1], [2, 2, 0]])
    conf = confusion_matrix(truth, pred, 3)
    assert conf.tolist() == [[1, 1, 0], [0, 1, 1], [1, 0, 1]]


def test_iou_pixel_accuracy_and_mean_by_hand():
    # class 0: 3 px truth, 2 right; class 1: 2 px truth, 1 right, +1 false positive; class 2: 1 px, 1 right
    truth = np.array([0, 0, 0, 1, 1, 2])
    pred = np.array([0, 0, 1, 1, 0, 2])
    conf = confusion_matrix(truth, pred, 3)
    iou = per_class_iou(conf)
    assert iou[0] == pytest.approx(2 / (3 + 3 - 2))  # n00 / (t0 + pred0 - n00)
    assert iou[1] == pytest.approx(1 / (2 + 2 - 1))
    assert iou[2] == pytest.approx(1.0)
    assert pixel_accuracy(conf) == pytest.approx(4 / 6)
    assert mean_iou(conf) == pytest.approx((1 / 3 + 1.0) / 2)  # parts only, background left out
    assert mean_iou(conf, include_background=True) == pytest.approx((0.5 + 1 / 3 + 1.0) / 3)


def test_a_class_absent_everywhere_has_no_iou_and_does_not_lower_the_mean():
    conf = confusion_matrix(np.array([0, 1, 1]), np.array([0, 1, 1]), 4)
    assert per_class_iou(conf)[2:] == [None, None]
    assert mean_iou(conf) == pytest.approx(1.0)


def test_a_class_only_predicted_scores_zero():
    conf = confusion_matrix(np.array([0, 0, 1]), np.array([0, 2, 1]), 3)
    assert per_class_iou(conf)[2] == 0.0
    assert mean_iou(conf) == pytest.approx(0.5)


def test_confusion_matrix_rejects_ids_out_of_range_and_size_mismatch():
    with pytest.raises(ValueError, match="outside 0..2"):
        confusion_matrix(np.array([0, 3]), np.array([0, 1]), 3)
    with pytest.raises(ValueError, match="differ in size"):
        confusion_matrix(np.array([0, 1]), np.array([0]), 3)


def test_pck_threshold_is_alpha_times_the_longer_box_side_over_visible_keypoints():
    truth = np.array([[10.0, 10.0], [50.0, 50.0], [0.0, 0.0], [20.0, 20.0]])
    # box 100 x 40 -> threshold 0.1 * 100 = 10 px
    pred = truth + np.array([[6.0, 8.0], [7.5, 7.5], [0.0, 0.0], [0.0, 0.0]])  # 10.0 (in), 10.6 (out)
    visible = np.array([True, True, True, False])
    assert pck_counts(pred, truth, visible, 100.0) == (2, 3)
    assert pck(pred, truth, visible, 100.0) == pytest.approx(2 / 3)
    assert pck(pred, truth, visible, 100.0, alpha=0.2) == pytest.approx(1.0)
    assert pck(pred, truth, np.zeros(4, bool), 100.0) is None


def test_pck_over_images_uses_each_image_box_and_a_nan_prediction_is_wrong():
    truth = np.zeros((2, 1, 2))
    pred = np.array([[[3.0, 0.0]], [[3.0, 0.0]]])
    assert pck_counts(pred, truth, np.ones((2, 1), bool), np.array([40.0, 20.0])) == (1, 2)
    pred[0, 0] = np.nan
    assert pck_counts(pred, truth, np.ones((2, 1), bool), np.array([40.0, 40.0])) == (1, 2)


def test_scores_accumulate_over_images():
    seg = SegmentationScore(("background", "wheel"))
    seg.add(np.array([[0, 1]]), np.array([[0, 1]]))
    seg.add(np.array([[0, 1]]), np.array([[1, 1]]))
    s = seg.summary()
    assert s["per_class_iou"]["wheel"] == pytest.approx(2 / 3)
    assert s["pixel_accuracy"] == pytest.approx(3 / 4)
    kp = KeypointScore(("a", "b"))
    kp.add(np.array([[0.0, 0.0], [5.0, 0.0]]), np.zeros((2, 2)), np.array([True, True]), 10.0)
    assert kp.summary()["pck"] == pytest.approx(0.5)
    assert kp.summary()["per_keypoint_pck"] == {"a": 1.0, "b": 0.0}


def test_left_and_right_of_a_part_merge_into_one_kind_for_the_part_iou():
    from perception.metrics import merge_classes, side_free_name

    names = ("background", "body", "mirror_left", "mirror_right")
    truth = np.array([0, 1, 2, 2, 3, 3])
    pred = np.array([0, 1, 3, 2, 2, 1])  # one mirror swapped for the other, one read as body
    conf = confusion_matrix(truth, pred, 4)
    merged, kinds = merge_classes(conf, names)
    assert kinds == ("background", "body", "mirror") and side_free_name("wheel") == "wheel"
    assert merged.sum() == conf.sum() and merged[2, 2] == 3 and merged[2, 1] == 1
    iou = per_class_iou(merged)
    assert iou[2] == 3 / 4 and per_class_iou(conf)[2] == 1 / 3
