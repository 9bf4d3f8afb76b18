"""Oracle perception on real renders: noise-free output is the truth, the noise has the configured
statistics, drops happen at the configured rates, and the simulator's truth stream delivers the
labels a local render gives for the same frame."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from app.sim.oracle_truth import SimWorldTruth, StreamTruth
from config import load_sim_config
from perception.oracle import GroundTruth, OracleNoise, OraclePerception, car_box_px, morph
from config.category import car_category
from sitl.render.render import SceneRenderer, project_keypoints
from sitl.render.truth_stream import TruthServer, render_truth
from sitl.physics.world import SimWorld

CAT = car_category()


@pytest.fixture(scope="module")
def world_and_frame():
    """The first camera frame of a sedan seen from the ground 6 m in front of it, a little to the side."""
    world = SimWorld(load_sim_config(), "sedan", start=(-6.0, 1.0, 0.0), seed=3)
    truth = SimWorldTruth(world)
    frames = []
    while not frames:
        world.step()
        frames = truth.poll_frames()
    return world, truth, frames[0]


class FixedTruth:
    """The same ground truth for every frame (noise statistics need many frames of one truth)."""

    def __init__(self, gt: GroundTruth):
        self.gt = gt

    def truth(self, frame_index, stamp_s):
        return self.gt


@pytest.fixture(scope="module")
def gt(world_and_frame) -> GroundTruth:
    world, truth, frame = world_and_frame
    return truth.truth(frame.index, frame.stamp_s)


def test_noise_free_oracle_output_is_the_truth(world_and_frame):
    world, truth, frame = world_and_frame
    det = OraclePerception(truth, CAT).process(frame.rgb, frame.stamp_s, frame.index)
    ref = world.renderer.render(world.data, frame.T_world_cam, what=("labels", "depth"))
    uv, visible = project_keypoints(world.scene, frame.T_world_cam, depth=ref.depth)
    assert visible.sum() >= 4 and (ref.labels > 0).mean() > 0.02  # a real view of the car
    np.testing.assert_array_equal(det.instance_labels, ref.labels)
    np.testing.assert_array_equal(det.keypoint_conf, visible.astype(float))
    np.testing.assert_allclose(det.keypoints_px[visible], uv[visible])
    assert np.isnan(det.keypoints_px[~visible]).all()
    ys, xs = np.nonzero(ref.labels)
    assert det.car_box_px == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    assert det.image_size == (frame.rgb.shape[1], frame.rgb.shape[0])
    assert set(det.instance_conf) == {CAT.instance_names[i] for i in np.unique(ref.labels) if i > 0}


def test_unknown_frame_gives_no_detections(world_and_frame):
    world, truth, frame = world_and_frame
    oracle = OraclePerception(truth, CAT)
    det = oracle.process(frame.rgb, frame.stamp_s, frame.index + 10_000)
    assert not det.car_mask.any() and not det.keypoint_conf.any() and det.car_box_px is None
    assert oracle.frames_without_truth == 1


def test_keypoint_noise_has_the_configured_std(gt):
    std = 2.5
    oracle = OraclePerception(FixedTruth(gt), CAT, OracleNoise(keypoint_px_std=std, seed=7))
    image = np.zeros(gt.instance_labels.shape + (3,), np.uint8)
    vis = gt.keypoint_visible
    err = np.concatenate([oracle.process(image, 0.0, i).keypoints_px[vis] - gt.keypoints_px[vis]
                          for i in range(300)])
    n = err.size
    assert abs(err.mean()) < 4 * std / math.sqrt(n)
    assert abs(err.std() - std) < 0.05 * std
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.1  # independent axes


def test_drop_probabilities_are_honoured(gt):
    image = np.zeros(gt.instance_labels.shape + (3,), np.uint8)
    n = 400
    oracle = OraclePerception(FixedTruth(gt), CAT, OracleNoise(drop_prob=0.3, seed=1))
    dets = [oracle.process(image, 0.0, i) for i in range(n)]
    empty = np.array([not d.car_mask.any() and not d.keypoint_conf.any() for d in dets])
    sigma = math.sqrt(0.3 * 0.7 / n)
    assert abs(empty.mean() - 0.3) < 4 * sigma
    full = [d for d in dets if d.car_mask.any()]
    assert all(np.array_equal(d.instance_labels, gt.instance_labels) for d in full)

    oracle = OraclePerception(FixedTruth(gt), CAT, OracleNoise(part_drop_prob=0.25, seed=2))
    seen = [i for i in np.unique(gt.instance_labels) if i > 1]
    kp_inst = CAT.keypoint_instance_ids()
    missed = {i: 0 for i in seen}
    for f in range(n):
        d = oracle.process(image, 0.0, f)
        assert d.car_mask.sum() == (gt.instance_labels > 0).sum()  # a missed part reads as body
        for i in seen:
            if not d.mask_of(i).any():
                missed[i] += 1
                assert not d.keypoint_conf[kp_inst == i].any()  # its keypoints go with it
    sigma = math.sqrt(0.25 * 0.75 / n)
    for i, m in missed.items():
        assert abs(m / n - 0.25) < 4 * sigma, (CAT.instance_names[i], m / n)


def test_mask_noise_erodes_and_dilates_within_bounds(gt):
    px = 3
    oracle = OraclePerception(FixedTruth(gt), CAT, OracleNoise(mask_erode_dilate_px=px, seed=4))
    image = np.zeros(gt.instance_labels.shape + (3,), np.uint8)
    car = gt.instance_labels > 0
    inner, outer = morph(car, -px), morph(car, px)
    areas = []
    for f in range(40):
        mask = oracle.process(image, 0.0, f).car_mask
        assert not (inner & ~mask).any() and not (mask & ~outer).any()
        areas.append(mask.sum())
    assert min(areas) < car.sum() < max(areas)  # both erosions and dilations happen


def test_same_seed_and_frame_give_the_same_noise(gt):
    noise = OracleNoise(keypoint_px_std=1.0, mask_erode_dilate_px=2, part_drop_prob=0.2, seed=5)
    image = np.zeros(gt.instance_labels.shape + (3,), np.uint8)
    a = OraclePerception(FixedTruth(gt), CAT, noise).process(image, 0.0, 17)
    other = OraclePerception(FixedTruth(gt), CAT, noise)
    other.process(image, 0.0, 3)  # a different history does not change frame 17's noise
    b = other.process(image, 0.0, 17)
    np.testing.assert_array_equal(a.instance_labels, b.instance_labels)
    np.testing.assert_array_equal(a.keypoints_px, b.keypoints_px)


def test_bad_noise_is_refused_with_its_key():
    with pytest.raises(ValueError, match="drop_prob"):
        OracleNoise(drop_prob=1.5)
    with pytest.raises(ValueError, match="keypoint_px_std"):
        OracleNoise(keypoint_px_std=-1.0)


def test_truth_stream_delivers_labels_matching_a_local_render(world_and_frame):
    world, _, frame = world_and_frame
    labels, uv, visible = render_truth(world, frame.T_world_cam)
    with TruthServer("127.0.0.1", 0) as server:
        assert not server.wants(frame.stamp_s)  # nobody listening: nothing rendered
        with StreamTruth(server.url, rate_hz=10.0, wait_s=2.0) as client:
            deadline = time.monotonic() + 3.0
            while server.client_count == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert server.wants(frame.stamp_s)
            server.publish(41, frame.stamp_s, labels, uv, visible, frame.T_world_cam)
            assert not server.wants(frame.stamp_s + 0.05) and server.wants(frame.stamp_s + 0.1)  # 10 Hz
            got = client.truth(41, frame.stamp_s)
            assert client.truth(40, frame.stamp_s) is None  # an older frame never comes
            T = client.T_world_cam(41)
    assert got is not None
    np.testing.assert_array_equal(got.instance_labels, labels)  # PNG: lossless
    np.testing.assert_array_equal(got.keypoint_visible, visible)
    np.testing.assert_allclose(got.keypoints_px[visible], uv[visible], atol=1e-3)
    np.testing.assert_allclose(T, frame.T_world_cam.as_matrix(), atol=1e-8)
    assert car_box_px(got.instance_labels) is not None


def test_real_time_simulator_serves_truth_of_its_video_frames():
    """``sim serve --truth``: frames rendered in the simulator's thread match a render made here."""
    from dataclasses import replace

    from control.geometry import Pose
    from sitl.mavlink.serve import RealTimeSim

    cfg = load_sim_config()
    cfg = replace(cfg, video=replace(cfg.video, port=0),
                  mavlink=replace(cfg.mavlink, offboard_port=0, gcs_port=0, offboard_local_port=0, gcs_local_port=0))
    sim = RealTimeSim(cfg, "sedan", (-6.0, 1.0, 0.0), seed=3, truth_port=0)
    thread = threading.Thread(target=sim.run, kwargs={"duration_s": 3.0}, daemon=True)
    thread.start()
    try:
        with StreamTruth(sim.truth.url, rate_hz=5.0, wait_s=2.0) as client:
            deadline = time.monotonic() + 2.5
            while len(client.received()) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            received = client.received()
            assert len(received) >= 2, f"truth frames arrived: {received}"
            index = received[-1][0]
            got, T = client.truth(index, 0.0), Pose.from_matrix(client.T_world_cam(index))
    finally:
        sim.stop_event.set()
        thread.join(timeout=5.0)
    with SceneRenderer(sim.world.scene) as renderer:  # this thread's own GL context
        ref = renderer.render(sim.world.scene.make_data(), T, what=("labels",)).labels
    assert (ref > 0).any()
    assert (got.instance_labels != ref).mean() < 1e-3  # same frame; the drone's own geoms are not drawn
    stamps = [stamp for _, stamp in received]
    assert all(b - a >= 0.2 - 1e-6 for a, b in zip(stamps, stamps[1:]))  # at most the asked 5 Hz


def _views():
    from sitl.cars.car import evaluation_car_names

    starts = [(-6.0, 1.0, 0.0), (0.5, -5.0, math.pi / 2), (6.0, 1.5, math.pi), (-1.0, 5.0, -math.pi / 2)]
    names = ["template", *evaluation_car_names()]
    return [(name, starts[i % len(starts)]) for i, name in enumerate(names)]


@pytest.mark.parametrize("car, start", _views(), ids=[name for name, _ in _views()])
def test_oracle_keypoints_lie_on_their_parts_for_every_car(car, start):
    """Noise-free oracle on the template and the 12 evaluation cars: visible part keypoints sit on
    their own part's mask (within 2 px), and the car fills part of the view."""
    world = SimWorld(load_sim_config(), car, start=start, seed=0)
    truth = SimWorldTruth(world)
    frames = []
    while not frames:
        world.step()
        frames = truth.poll_frames()
    f = frames[0]
    det = OraclePerception(truth, CAT).process(f.rgb, f.stamp_s, f.index)
    assert det.car_mask.mean() > 0.01 and det.car_box_px is not None
    kp_inst = CAT.keypoint_instance_ids()
    h, w = det.instance_labels.shape
    checked = 0
    for k in det.confident_keypoints(0.5):
        if CAT.instance_names[kp_inst[k]] == "window":
            continue  # window keypoints are the glass's corners: on its edge
        u, v = (int(round(c)) for c in det.keypoints_px[k])
        patch = det.instance_labels[max(0, v - 2):min(h, v + 3), max(0, u - 2):min(w, u + 3)]
        assert kp_inst[k] in patch, (CAT.keypoint_names[k], np.unique(patch))
        checked += 1
    assert checked >= 2
