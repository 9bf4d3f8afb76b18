"""Multiview log-odds fusion (paper sec. 7.1.3, eq. 8-10): warping, improvement over single frames, bounds."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.config import FusionConfig
from config.loader import ConfigError
from perception.config import load_perception_config
from perception.fusion import LogOddsFusion, NoFusion, forward_warp, log_softmax, make_fusion, prior_weight

W, H = 160, 120


def texture(rng: np.random.Generator, size=(2 * H, 2 * W)) -> np.ndarray:
    """A smooth random grey texture (optical flow needs one), uint8."""
    img = cv2.GaussianBlur(rng.random(size).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``img`` moved by (dx, dy) pixels, cut to W x H from its centre."""
    m = np.float32([[1, 0, dx - W / 2], [0, 1, dy - H / 2]])
    return cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def scene_labels(dx: float, dy: float) -> np.ndarray:
    """True labels: class 1 a rectangle, class 2 a disc, both moving with the texture."""
    lab = np.zeros((H, W), np.uint8)
    x0, y0 = int(round(40 + dx)), int(round(30 + dy))
    lab[y0:y0 + 40, x0:x0 + 50] = 1
    cv2.circle(lab, (int(round(110 + dx)), int(round(70 + dy))), 18, 2, -1)
    return lab


def noisy_log_probs(labels: np.ndarray, rng: np.random.Generator, classes: int = 3, noise: float = 1.6) -> np.ndarray:
    """What a noisy network would say: logits 1.0 on the true class plus Gaussian noise, log-softmaxed."""
    logits = np.eye(classes, dtype=np.float32)[labels].transpose(2, 0, 1) * 1.0
    logits += rng.normal(0.0, noise, logits.shape).astype(np.float32)
    return log_softmax(logits)


def mean_iou(pred: np.ndarray, truth: np.ndarray, classes: int = 3, margin: int = 8) -> float:
    p, t = pred[margin:-margin, margin:-margin], truth[margin:-margin, margin:-margin]
    return float(np.mean([((p == c) & (t == c)).sum() / max(((p == c) | (t == c)).sum(), 1) for c in range(classes)]))


def rgb(grey: np.ndarray) -> np.ndarray:
    return np.dstack([grey] * 3)


def confident(labels: np.ndarray, classes: int, margin: float) -> np.ndarray:
    """Log-probabilities of a network that says the true class with logit ``margin`` over the others."""
    return log_softmax(np.eye(classes, dtype=np.float32)[labels].transpose(2, 0, 1) * margin)


def sliding_part(tex: np.ndarray, t: int, step_px: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A static grey texture with a small red part (class 1, 5 x 12 px) sliding right ``step_px`` a frame
    on its own: the flow follows the background, not the part (like a taillight on a turning car)."""
    img = rgb(shifted(tex, 0, 0))
    lab = np.zeros((H, W), np.uint8)
    x0 = int(40 + step_px * t)
    lab[60:65, x0:x0 + 12] = 1
    img[lab == 1] = (220, 30, 30)
    return img, lab


def part_iou(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(((pred == 1) & (truth == 1)).sum() / max(((pred == 1) | (truth == 1)).sum(), 1))


@pytest.mark.parametrize("dx, dy", [(3.0, 0.0), (-2.0, 4.0), (2.5, -1.5)])
def test_forward_warp_moves_values_along_the_flow(dx, dy):
    values = np.zeros((1, H, W), np.float32)
    values[0, 40:70, 50:90] = 1.0
    flow = np.zeros((H, W, 2), np.float32)
    flow[..., 0], flow[..., 1] = dx, dy
    warped, hole = forward_warp(values, flow)
    expected = cv2.warpAffine(values[0], np.float32([[1, 0, dx], [0, 1, dy]]), (W, H))
    assert np.abs(warped[0] - expected)[~hole].max() < 0.06
    # holes are the strip the motion uncovers at the border, nothing inside
    assert hole[H // 4:-H // 4, W // 4:-W // 4].sum() == 0
    assert hole.any()


def test_a_moving_pattern_is_warped_onto_its_new_place_by_real_optical_flow():
    rng = np.random.default_rng(1)
    tex = texture(rng)
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H), p_min=1e-4))
    certain = lambda lab: log_softmax(np.eye(3, dtype=np.float32)[lab].transpose(2, 0, 1) * 8.0)
    fusion.update(rgb(shifted(tex, 0, 0)), certain(scene_labels(0, 0)))
    uniform = np.full((3, H, W), -np.log(3), np.float32)  # the current frame says nothing
    fused = fusion.update(rgb(shifted(tex, 4, 3)), uniform)
    assert fusion.resets == 0
    assert mean_iou(fused.argmax(0), scene_labels(4, 3)) > 0.9
    assert mean_iou(fused.argmax(0), scene_labels(0, 0)) < 0.8  # it did move


# Independent noise in every frame: eq. 10 as printed (prior weight 1) averages it over all frames, the
# default forgetting factor 0.5 over about two (1 / (1 - 0.5)); it gains less, but still clearly.
@pytest.mark.parametrize("prior_weight, photo_sigma, margin", [(1.0, 0.0, 0.15), (FusionConfig().prior_weight,
                                                                              FusionConfig().photo_sigma, 0.06)])
@pytest.mark.parametrize("p_min", [1e-3, FusionConfig().p_min])
@pytest.mark.parametrize("motion_px", [(0.0, 0.0), (2.0, 1.0)])
def test_fusing_noisy_frames_beats_single_frames(motion_px, p_min, prior_weight, photo_sigma, margin):
    rng = np.random.default_rng(7)
    tex = texture(rng)
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H), p_min=p_min, prior_weight=prior_weight,
                                        photo_sigma=photo_sigma))
    single, fused_iou = [], []
    for t in range(8):
        dx, dy = motion_px[0] * t, motion_px[1] * t
        truth = scene_labels(dx, dy)
        lp = noisy_log_probs(truth, rng)
        fused = fusion.update(rgb(shifted(tex, dx, dy)), lp)
        single.append(mean_iou(lp.argmax(0), truth))
        fused_iou.append(mean_iou(fused.argmax(0), truth))
    assert fusion.resets == 0
    assert fused_iou[0] == pytest.approx(single[0])  # the first frame has no history
    assert np.mean(fused_iou[4:]) > np.mean(single[4:]) + margin, (single, fused_iou)


def test_fused_probabilities_stay_clamped_and_new_evidence_wins_back():
    rng = np.random.default_rng(3)
    frame = rgb(shifted(texture(rng), 0, 0))
    p_min = 0.05
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H), p_min=p_min))
    says = lambda c: log_softmax(np.eye(3, dtype=np.float32)[np.full((H, W), c)].transpose(2, 0, 1) * 3.0)
    for _ in range(30):
        fused = fusion.update(frame, says(1))
    assert fused.max() <= 0.0 and fused.min() >= np.log(p_min) - 1e-6
    assert (fused.argmax(0) == 1).all()
    for n in range(1, 10):
        fused = fusion.update(frame, says(2))
        if (fused.argmax(0) == 2).all():
            break
    assert n <= 2  # clamping kept class 1 from becoming certain: two contrary frames overturn 30


def test_a_scene_change_resets_the_fusion():
    rng = np.random.default_rng(5)
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H)))
    lp = noisy_log_probs(scene_labels(0, 0), rng)
    fusion.update(rgb(shifted(texture(rng), 0, 0)), lp)
    other = noisy_log_probs(scene_labels(0, 0), rng)
    fused = fusion.update(rgb(shifted(texture(np.random.default_rng(99)), 0, 0)), other)
    assert fusion.resets == 1 and fusion.last_reset_reason
    np.testing.assert_allclose(fused, np.clip(other, np.log(FusionConfig().p_min), 0), atol=1e-5)


def test_no_fusion_passes_the_current_frame_through():
    lp = noisy_log_probs(scene_labels(0, 0), np.random.default_rng(0))
    f = make_fusion(FusionConfig(), enabled=False)
    assert isinstance(f, NoFusion)
    assert f.update(np.zeros((H, W, 3), np.uint8), lp) is lp
    assert isinstance(make_fusion(FusionConfig()), LogOddsFusion)


EQ10_AS_PRINTED = dict(prior_weight=1.0, photo_sigma=0.0)  # the paper's eq. 10 without the weights


@pytest.mark.parametrize("weights, smeared", [(EQ10_AS_PRINTED, True), ({}, False),
                                              (dict(prior_weight=1.0, photo_sigma=10.0), False)])
def test_a_small_part_moving_on_its_own_is_not_smeared(weights, smeared):
    """The failure seen on held-out sequences (config/perception.yaml): the flow follows the background,
    the previous belief in the part lands where the part was, and with eq. 10 as printed it outvotes the
    current frame; the photometric check (the warped image is not red there any more) prevents it."""
    tex = texture(np.random.default_rng(11))
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H), **weights))
    ious = []
    for t in range(10):
        img, lab = sliding_part(tex, t)
        ious.append(part_iou(fusion.update(img, confident(lab, 2, 2.0)).argmax(0), lab))
    assert fusion.resets == 0
    if smeared:
        assert np.mean(ious[3:]) < 0.8, ious
    else:
        assert min(ious) > 0.95, ious


def test_the_forgetting_factor_bounds_the_evidence():
    """Constant evidence l: state s_t = l + w s_t-1 (up to the normaliser) -> l / (1 - w), not the clamp."""
    frame = rgb(shifted(texture(np.random.default_rng(2)), 0, 0))
    lab = np.zeros((H, W), np.uint8)
    lab[:, W // 2:] = 1
    lp = confident(lab, 3, 1.0)
    for w in (0.5, 0.25):
        fusion = LogOddsFusion(FusionConfig(size_px=(W, H), p_min=1e-6, prior_weight=w))
        for _ in range(25):
            fused = fusion.update(frame, lp)
        np.testing.assert_allclose(fused, log_softmax(lp / (1.0 - w)), atol=1e-3)
    assert FusionConfig().prior_weight < 1.0


def test_a_flicker_is_corrected_by_the_previous_frames():
    """A static view, the network right for six frames, then wrong on a patch with less confidence than
    the history holds: the fused result stays right, the single frame is wrong."""
    frame = rgb(shifted(texture(np.random.default_rng(4)), 0, 0))
    truth = scene_labels(0, 0)
    fusion = LogOddsFusion(FusionConfig(size_px=(W, H)))
    for _ in range(6):
        fusion.update(frame, confident(truth, 3, 1.5))
    flicker = truth.copy()
    flicker[35:65, 45:85] = 2
    fused = fusion.update(frame, confident(flicker, 3, 1.0))
    assert mean_iou(confident(flicker, 3, 1.0).argmax(0), truth) < 0.7
    assert mean_iou(fused.argmax(0), truth) > 0.99


def test_prior_weight_is_the_forgetting_factor_times_the_photometric_check():
    rng = np.random.default_rng(6)
    prev = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    cur = prev.copy()
    cur[10:20, 10:20] = np.clip(prev[10:20, 10:20].astype(int) + 10, 0, 255).astype(np.uint8)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    w = prior_weight(prev, cur, xs, ys, 0.5, 10.0)
    diff = np.abs(cur.astype(float) - prev.astype(float)).mean(2)
    np.testing.assert_allclose(w, 0.5 * np.exp(-(diff / 10.0) ** 2), rtol=1e-5)
    assert w[0, 0] == pytest.approx(0.5) and w[12, 12] < 0.5 * np.exp(-0.5)
    np.testing.assert_array_equal(prior_weight(prev, cur, xs, ys, 0.8, 0.0), np.float32(0.8))


@pytest.mark.parametrize("key, value", [("prior_weight", 1.5), ("prior_weight", -0.1), ("photo_sigma", -1.0)])
def test_bad_fusion_weights_in_the_yaml_name_file_and_key(tmp_path, key, value):
    path = tmp_path / "perception.yaml"
    path.write_text(f"fusion:\n  {key}: {value}\n")
    with pytest.raises(ConfigError, match=rf"perception\.yaml.*{key}"):
        load_perception_config(path)
