"""The networks: shapes, table 1, the crop geometry, heatmap decoding, checkpoints, and that they can learn."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.models import (build_keypoint_net, build_segmenter, decode_heatmaps, default_input_size,
                               heatmap_targets, load_checkpoint, model_from_checkpoint, preprocess, save_checkpoint)
from perception.models.common import (IMAGENET_MEAN_RGB, IMAGENET_STD_RGB, count_parameters, crop_image,
                                      crop_to_frame_px, frame_to_crop_px, square_box)
from perception.models.dilated import DilatedVGG16

torch.set_num_threads(1)


@pytest.mark.parametrize("arch, size, stacks", [("lite", 128, 2), ("paper", 64, 8)])
def test_keypoint_net_gives_one_quarter_resolution_heatmap_per_keypoint_per_stack(arch, size, stacks):
    net = build_keypoint_net(arch, 14).eval()
    with torch.no_grad():
        out = net(torch.zeros(2, 3, size, size))
    assert isinstance(out, list) and len(out) == stacks
    assert all(o.shape == (2, 14, size // 4, size // 4) for o in out)


@pytest.mark.parametrize("hw", [(120, 160), (100, 132), (160, 160)])
def test_lite_segmenter_gives_logits_at_input_resolution(hw):
    net = build_segmenter("lite", 8).eval()
    with torch.no_grad():
        assert net(torch.zeros(1, 3, *hw)).shape == (1, 8, *hw)
    assert count_parameters(net) < 150_000  # the CPU size (notes/machine.md: ~0.04-0.1 M)


def test_paper_segmenter_is_table_1():
    net = DilatedVGG16(15).eval()
    vgg16_convs = 14_714_688  # conv1_1 ... conv5_3 of VGG-16, weights and biases
    fc6 = 7 * 7 * 512 * 4096 + 4096
    fc7 = 4096 * 4096 + 4096
    final = 4096 * 15 + 15
    assert count_parameters(net) == vgg16_convs + fc6 + fc7 + final + 15 * 16 * 16
    dilations = [m.dilation[0] for m in net.features if isinstance(m, torch.nn.Conv2d)]
    assert dilations == [1] * 10 + [2, 2, 2, 4, 1, 1]
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in net.features) == 3  # pool4, pool5 dropped
    with torch.no_grad():
        feat = net.features(torch.zeros(1, 3, 96, 96))
        assert feat.shape == (1, 15, 12, 12)  # 1/8 (table 1: 47 for 376)
        assert net(torch.zeros(1, 3, 96, 96)).shape == (1, 15, 96, 96)


def test_deconvolution_starts_as_bilinear_upsampling():
    net = DilatedVGG16(3)
    with torch.no_grad():
        up = net.upsample(torch.ones(1, 3, 12, 12))
    assert up.shape[-1] == 96
    np.testing.assert_allclose(up[0, :, 8:-8, 8:-8].numpy(), 1.0, atol=1e-5)


def test_preprocess_normalises_with_imagenet_statistics():
    img = np.zeros((4, 6, 3), np.uint8)
    img[0, 0] = 255
    x = preprocess(img)
    assert x.shape == (1, 3, 4, 6) and x.dtype == torch.float32
    for c in range(3):
        assert x[0, c, 0, 0].item() == pytest.approx((1 - IMAGENET_MEAN_RGB[c]) / IMAGENET_STD_RGB[c], rel=1e-5)
        assert x[0, c, 1, 1].item() == pytest.approx(-IMAGENET_MEAN_RGB[c] / IMAGENET_STD_RGB[c], rel=1e-5)
    assert preprocess(np.stack([img, img])).shape == (2, 3, 4, 6)
    with pytest.raises(ValueError, match="uint8"):
        preprocess(img.astype(np.float32))


def test_square_box_is_padded_centred_and_square():
    box = square_box((100, 50, 300, 150), pad_frac=0.1)
    assert box.side_px == pytest.approx(240)
    x0, y0, x1, y1 = box.as_xyxy()
    assert (x0 + x1) / 2 == pytest.approx(200) and (y0 + y1) / 2 == pytest.approx(100)
    with pytest.raises(ValueError):
        square_box((10, 10, 10, 20))


@pytest.mark.parametrize("box_xyxy, out_px", [((100, 80, 420, 300), 128), ((300, 200, 360, 250), 160),
                                              ((-50, 300, 200, 520), 160)])
def test_crop_maps_frame_pixels_to_crop_pixels_and_back(box_xyxy, out_px):
    rng = np.random.default_rng(0)
    box = square_box(box_xyxy, 0.1)
    uv = rng.uniform(0, 480, (20, 2))
    np.testing.assert_allclose(crop_to_frame_px(frame_to_crop_px(uv, box, out_px), box, out_px), uv, atol=1e-9)
    frame = np.zeros((480, 640), np.uint8)
    u, v = 0.5 * (box_xyxy[0] + box_xyxy[2]) + 7, 0.5 * (box_xyxy[1] + box_xyxy[3]) - 5
    frame[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3] = 255  # a 5 px square centred on (int u, int v)
    crop = crop_image(frame, box, out_px).astype(float)
    ys, xs = np.mgrid[0:out_px, 0:out_px]
    centre = np.array([(xs * crop).sum(), (ys * crop).sum()]) / crop.sum()
    expected = frame_to_crop_px(np.array([[int(u), int(v)]]), box, out_px)[0]
    assert np.abs(centre - expected).max() < 0.6 * max(1.0, out_px / box.side_px)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.3, -0.2), (-0.45, 0.4), (1.7, 2.2)])
def test_heatmap_peaks_decode_to_sub_pixel_positions_with_confidence(offset):
    crop = 128
    uv = np.array([[40.0 + offset[0], 70.0 + offset[1]], [90.0, 20.0], [10.0, 10.0]])
    heat = heatmap_targets(uv, np.array([True, True, False]), crop)
    assert heat.shape == (3, 32, 32)
    got, conf = decode_heatmaps(torch.from_numpy(heat))
    assert np.abs(got[:2] - uv[:2]).max() < 0.5  # crop pixels (a heatmap cell is 4)
    assert conf[0] > 0.85 and conf[1] > 0.85 and conf[2] == 0.0


def test_checkpoint_round_trip_rebuilds_the_same_network(tmp_path):
    torch.manual_seed(0)
    net = build_segmenter("lite", 3).eval()
    names = ["background", "body", "wheel"]
    path = save_checkpoint(tmp_path / "w" / "best.pt", net, arch="lite", kind="segmentation", names=names,
                           input_size=(160, 120), meta={"stage": 1})
    ckpt = load_checkpoint(path)
    assert ckpt["names"] == names and ckpt["input_size"] == [160, 120] and ckpt["meta"]["stage"] == 1
    again = model_from_checkpoint(ckpt, str(path))
    x = torch.randn(1, 3, 40, 56)
    with torch.no_grad():
        torch.testing.assert_close(again(x), net(x))


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"arch": "lite"}, bad)
    with pytest.raises(ValueError, match="bad.pt.*lacks"):
        load_checkpoint(bad)
    net = build_segmenter("lite", 3)
    path = save_checkpoint(tmp_path / "three.pt", net, arch="lite", kind="segmentation", names=["a", "b", "c"],
                           input_size=(64, 64))
    ckpt = load_checkpoint(path)
    ckpt["num_outputs"], ckpt["names"] = 4, ["a", "b", "c", "d"]
    with pytest.raises(ValueError, match="three.pt: weights do not fit"):
        model_from_checkpoint(ckpt, str(path))
    with pytest.raises(ValueError, match="kind"):
        save_checkpoint(tmp_path / "x.pt", net, arch="lite", kind="depth", names=["a"], input_size=(64, 64))


def test_unknown_arch_is_refused():
    with pytest.raises(ValueError, match="unknown arch 'huge'"):
        build_segmenter("huge", 3)
    assert default_input_size("keypoints", "lite") == (128, 128)
    assert default_input_size("segmentation", "paper", 2) == (376, 376)


def _fit(net, x, loss_fn, steps):
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    net.train()
    for _ in range(steps):
        opt.zero_grad()
        loss = loss_fn(net(x))
        loss.backward()
        opt.step()
    return net.eval()


def test_lite_segmenter_learns_a_scene():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    labels = np.zeros((64, 64), np.int64)
    labels[16:48, 10:40] = 1
    labels[40:56, 44:60] = 2
    img = np.full((64, 64, 3), 100, np.uint8) + rng.integers(0, 20, (64, 64, 3), dtype=np.uint8)
    img[labels == 1] = (200, 40, 40)
    img[labels == 2] = (40, 200, 40)
    target = torch.from_numpy(labels)[None]
    net = _fit(build_segmenter("lite", 3), preprocess(img), lambda y: torch.nn.functional.cross_entropy(y, target), 60)
    with torch.no_grad():
        acc = (net(preprocess(img)).argmax(1) == target).float().mean().item()
    assert acc > 0.95


def test_lite_hourglass_learns_where_a_keypoint_is():
    torch.manual_seed(0)
    img = np.full((64, 64, 3), 60, np.uint8)
    img[30:38, 18:26] = 255  # keypoint 0 at the bright square's centre, keypoint 1 not visible
    uv = np.array([[21.5, 33.5], [0.0, 0.0]])
    target = torch.from_numpy(heatmap_targets(uv, np.array([True, False]), 64))[None]
    net = _fit(build_keypoint_net("lite", 2), preprocess(img),
               lambda outs: sum(torch.nn.functional.mse_loss(o, target) for o in outs), 80)
    with torch.no_grad():
        got, conf = decode_heatmaps(net(preprocess(img))[-1][0])
    assert np.linalg.norm(got[0] - uv[0]) < 3.0
    assert conf[0] > 0.5 and conf[1] < 0.3


@pytest.mark.parametrize("build", [lambda: build_segmenter("lite", 5), lambda: build_keypoint_net("lite", 3)])
def test_folding_batchnorm_keeps_the_outputs(build):
    from perception.models.common import fold_batchnorm

    torch.manual_seed(0)
    net = build()
    for m in net.modules():  # non-trivial statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    net.eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        before = net(x)
        fold_batchnorm(net)
        after = net(x)
    assert any(isinstance(m, torch.nn.Identity) for m in net.modules())
    for b, a in zip(before if isinstance(before, list) else [before], after if isinstance(after, list) else [after]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_a_fine_skip_segmenter_round_trips_through_its_checkpoint_options(tmp_path):
    from perception.models.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
    from perception.models.factory import build_segmenter

    net = build_segmenter("lite", 5, fine_skip=True).eval()
    x = torch.rand(1, 3, 64, 64)
    path = tmp_path / "fine.pt"
    save_checkpoint(path, net, arch="lite", kind="segmentation", names=["background", "a", "b", "c", "d"],
                    input_size=(64, 64), meta={"stage": 2, "net_options": {"fine_skip": True}})
    back = model_from_checkpoint(load_checkpoint(path))
    assert back.fine is not None and torch.allclose(back(x), net(x))
    plain = load_checkpoint(path)
    plain["meta"] = {"stage": 2}  # the same weights without the option do not fit the coarse net
    with pytest.raises(ValueError, match="do not fit"):
        model_from_checkpoint(plain, "fine.pt")
    with pytest.raises(ValueError, match="lite segmenter only"):
        build_segmenter("paper", 5, fine_skip=True)
