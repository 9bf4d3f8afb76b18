"""The ONNX Runtime backend (perception/backends.py, perception/models/onnx_export.py): the same detections
as torch, its configuration errors, and a cache that never serves a stale export."""

from __future__ import annotations

import dataclasses
import shutil
import sys

import numpy as np
import pytest
import torch

from perception.backends import BackendUnavailable, make_runner
from perception.cnn import CnnPerception
from perception.config import PerceptionConfig, load_perception_config
from perception.models import build_segmenter, save_checkpoint
from perception.models.bundle import Network, load_bundle, random_bundle
from perception.models.checkpoint import load_checkpoint, model_from_checkpoint
from perception.models.onnx_export import cache_path, onnx_bytes

from cnn_doubles import CAT, colour_bundle

pytest.importorskip("onnxruntime")
pytestmark = pytest.mark.integration


def test_both_backends_give_the_same_logits_and_heatmaps():
    bundle = random_bundle("lite", CAT.keypoint_names, CAT.classes, seed=3)
    torch.manual_seed(0)
    for net, batch, keypoints in ((bundle.car, 1, False), (bundle.parts, 2, False), (bundle.keypoints, 1, True)):
        w, h = net.input_size
        x = torch.randn(batch, 3, h, w)
        with torch.inference_mode():
            want = make_runner(net, "torch", 1, keypoints)(x)
            got = make_runner(net, "onnxruntime", 1, keypoints)(x)
        assert got.shape == want.shape and float((got - want).abs().max()) < 1e-4, net.input_size


def test_the_shipped_weights_detect_the_same_under_both_backends(tmp_path):
    """Rendered frames at 640x480 through the whole perception: the same instance masks up to a few
    pixels and keypoints within 0.5 px (measured: identical masks, keypoints within 2e-4 px)."""
    from sitl.datagen.dataset import synthesize
    from perception.datasets.synthetic import SyntheticSet

    config = load_perception_config()
    shipped = config.weights_path()
    if not (shipped / "keypoints" / "best.pt").is_file():
        pytest.fail(f"no shipped weights under {shipped} (issue 4 ships them)")
    weights = tmp_path / "weights"  # the export cache lands next to the copies, not in the repository
    for sub in ("keypoints", "segmentation-stage1", "segmentation-stage2", "segmentation-focus"):
        if (shipped / sub / "best.pt").is_file():
            (weights / sub).mkdir(parents=True)
            shutil.copy(shipped / sub / "best.pt", weights / sub / "best.pt")
    data = tmp_path / "set"
    synthesize(data, 4, seed=11, cars=["sedan", "coupe"], size=(640, 480), progress=False, views_per_car=2)
    runs = {b: CnnPerception(dataclasses.replace(config, backend=b), load_bundle(weights, config.arch), fusion=True)
            for b in ("torch", "onnxruntime")}
    assert (weights / "keypoints" / "onnx").is_dir()
    seen = 0
    frames = SyntheticSet(data)
    for i in range(len(frames)):
        image = np.ascontiguousarray(frames[i].image_rgb)
        a, b = (runs[k].process(image, i / 30.0, i) for k in runs)
        assert int((a.instance_labels != b.instance_labels).sum()) <= 10, i
        found = np.isfinite(a.keypoints_px).all(1)
        assert np.array_equal(found, np.isfinite(b.keypoints_px).all(1))
        assert np.abs(a.keypoints_px - b.keypoints_px)[found].max(initial=0.0) < 0.5, i
        assert np.abs(a.keypoint_conf - b.keypoint_conf).max() < 1e-3, i
        seen += int(found.any())
    assert seen >= 2  # the car was found, so every network ran


def test_a_bad_backend_is_an_error_naming_the_key(tmp_path):
    from config.loader import ConfigError

    bad = tmp_path / "perception.yaml"
    bad.write_text("backend: tensorrt\n")
    with pytest.raises(ConfigError, match="backend.*'torch', 'onnxruntime'.*tensorrt"):
        load_perception_config(bad)


def test_without_onnxruntime_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime -> ImportError
    bundle = random_bundle("lite", CAT.keypoint_names, CAT.classes)
    with pytest.raises(BackendUnavailable, match=r"onnxruntime.*pip install onnxruntime.*backend: torch"):
        CnnPerception(PerceptionConfig(backend="onnxruntime"), bundle, CAT)


def test_a_network_that_does_not_export_names_itself_and_the_way_out():
    with pytest.raises(BackendUnavailable, match="could not export the (keypoints|car_segmenter|part_segmenter) "
                                                 "network.*backend: torch"):
        CnnPerception(PerceptionConfig(backend="onnxruntime"), colour_bundle(), CAT)


def _checkpoint(path, seed):
    torch.manual_seed(seed)
    return save_checkpoint(path, build_segmenter("lite", 3).eval(), arch="lite", kind="segmentation",
                           names=["background", "a", "b"], input_size=(64, 48), meta={"stage": 1})


def _network(path) -> Network:
    ckpt = load_checkpoint(path)
    return Network(model_from_checkpoint(ckpt, str(path)), tuple(ckpt["names"]), tuple(ckpt["input_size"]),
                   source=str(path))


def test_a_retrained_checkpoint_never_runs_a_stale_export(tmp_path):
    path = _checkpoint(tmp_path / "seg" / "best.pt", seed=1)
    first = cache_path(path)
    make_runner(_network(path), "onnxruntime", 1, keypoints=False)
    assert first.is_file()
    assert onnx_bytes(torch.nn.Identity(), (64, 48), False, path) == first.read_bytes()  # a hit: no export

    _checkpoint(path, seed=2)  # retrained in place: same file name, other weights
    assert cache_path(path) != first
    net = _network(path)
    x = torch.randn(1, 3, 48, 64)
    with torch.inference_mode():
        want = make_runner(net, "torch", 1, keypoints=False)(x)
        got = make_runner(net, "onnxruntime", 1, keypoints=False)(x)
    assert float((got - want).abs().max()) < 1e-4  # the new weights ran, not the cached old ones
    assert cache_path(path).is_file() and not first.exists()  # the stale export is gone


def test_the_bench_interleaves_backends_on_the_same_frames(tmp_path, capsys):
    from app.cli.cli import main

    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'none'}\n")  # random weights
    out = tmp_path / "b.json"
    assert main(["bench", "perception", "--out", str(out), "--config", str(cfg), "--iterations", "2",
                 "--paper-iterations", "0", "--backends", "torch", "onnxruntime"]) == 0
    printed = capsys.readouterr().out
    assert "lite (torch): median" in printed and "lite (onnxruntime): median" in printed
    saved = __import__("json").loads(out.read_text())
    assert saved["backends"] == ["torch", "onnxruntime"]
    by = saved["lite"]["by_backend"]
    assert set(by) == {"torch", "onnxruntime"} and saved["lite"]["median_ms"] == by["torch"]["median_ms"]
    assert all(t["iterations"] == 2 and {"keypoints", "part_segmenter"} <= set(t["stages"]) for t in by.values())
