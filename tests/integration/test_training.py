"""Training (one process, resume, torchrun DDP) and eval-perception on a tiny rendered set."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli.cli import main as cli_main
from perception.datasets import SyntheticSet
from perception.evaluate import evaluate_set, sequences_of
from perception.models.checkpoint import load_checkpoint, model_from_checkpoint
from perception.train.config import TrainConfig
from perception.train.data import class_weights
from perception.train.loop import train
from perception.types import Detections

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
TINY = {1: "40x30", 2: "32"}  # input sizes small enough for seconds-long runs


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """8 rendered images of 2 cars at 160x120; the first car's 4 views marked as one sequence."""
    from sitl.datagen.dataset import synthesize

    out = tmp_path_factory.mktemp("tiny") / "set"
    synthesize(out, 8, seed=2, size=(160, 120), progress=False, views_per_car=4)
    lines = (out / "samples.jsonl").read_text().splitlines()
    recs = [json.loads(line) for line in lines]
    for frame, rec in enumerate(recs[:4]):
        rec["sequence"] = {"id": "car0", "frame": frame}
    (out / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return out


def _cfg(data, out, kind="segmentation", stage=2, **kw):
    size = TINY[1] if kind == "segmentation" and stage == 1 else TINY[2]
    w, h = (int(v) for v in (size.split("x") if "x" in size else (size, size)))
    base = dict(kind=kind, arch="lite", data=data, out=out, stage=stage, epochs=1, batch=2, threads=1,
                input_size=(w, h), progress=False, val_fraction=0.5)
    return TrainConfig(**{**base, **kw})


def _log(out):
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_one_process_training_writes_checkpoints_and_a_log_that_inference_reads(tiny_set, tmp_path):
    out = tmp_path / "segmentation-stage2"
    summary = train(_cfg(tiny_set, out, class_weighting="median_frequency", epochs=2, max_steps_per_epoch=2))
    assert summary["epoch"] == 2 and summary["step"] == 4
    log = _log(out)
    assert [r["event"] for r in log] == ["start", "epoch", "epoch"]
    assert log[0]["val_cars"] and log[0]["train_samples"] > 0 and log[0]["names"][0] == "background"
    for r in log[1:]:
        assert 0.0 <= r["pixel_accuracy"] <= 1.0 and set(r["per_class_iou"]) == set(log[0]["names"])
    ckpt = load_checkpoint(out / "best.pt")
    assert ckpt["kind"] == "segmentation" and ckpt["meta"]["stage"] == 2 and ckpt["input_size"] == [32, 32]
    assert "resume" not in ckpt["meta"] and ckpt["meta"]["pad_frac"] == 0.1
    w = np.array(ckpt["meta"]["class_weights"])
    assert np.allclose(ckpt["meta"]["logit_bias"], -np.log(w))
    net = model_from_checkpoint(ckpt)
    assert net(torch.zeros(1, 3, 32, 32)).shape == (1, 8, 32, 32)


def test_resume_continues_from_latest_and_a_used_folder_is_not_overwritten(tiny_set, tmp_path):
    out = tmp_path / "kp"
    train(_cfg(tiny_set, out, kind="keypoints", max_steps_per_epoch=1))
    first = load_checkpoint(out / "latest.pt")
    assert first["meta"]["epoch"] == 1 and first["meta"]["resume"]["optimizer"]["state"]
    with pytest.raises(ValueError, match="already holds a training"):
        train(_cfg(tiny_set, out, kind="keypoints", max_steps_per_epoch=1))
    with pytest.raises(ValueError, match="not the"):
        train(_cfg(tiny_set, out, kind="segmentation", resume=True, epochs=2, max_steps_per_epoch=1))
    summary = train(_cfg(tiny_set, out, kind="keypoints", resume=True, epochs=2, max_steps_per_epoch=1, workers=1))
    assert summary["epoch"] == 2 and summary["step"] == 2
    assert [r["event"] for r in _log(out)] == ["start", "epoch", "resume", "epoch"]
    second = load_checkpoint(out / "latest.pt")
    moved = [not torch.equal(first["state_dict"][k], second["state_dict"][k]) for k in first["state_dict"]]
    assert any(moved)
    with pytest.raises(ValueError, match="--resume: .*latest.pt not found"):
        train(_cfg(tiny_set, tmp_path / "empty", kind="keypoints", resume=True))


def test_training_lowers_the_loss_on_a_fixed_set(tiny_set, tmp_path):
    summary = train(_cfg(tiny_set, tmp_path / "s1", stage=1, epochs=4, augment=False, lr=3e-3, batch=4,
                         val_fraction=0.0))
    log = _log(tmp_path / "s1")
    assert log[-1]["train_loss"] < log[1]["train_loss"]
    assert summary["best_epoch"] is not None and "mean_iou" not in summary  # no held-out cars asked for


def test_two_sets_train_together_each_split_by_car(tiny_set, tmp_path):
    one = train(_cfg(tiny_set, tmp_path / "one", stage=1, max_steps_per_epoch=1))
    two = train(_cfg((tiny_set, tiny_set), tmp_path / "two", stage=1, max_steps_per_epoch=1))
    log1, log2 = _log(tmp_path / "one")[0], _log(tmp_path / "two")[0]
    assert log2["train_samples"] == 2 * log1["train_samples"] and len(log2["val_cars"]) == 2 * len(log1["val_cars"])
    assert all(c.startswith("set/") for c in log2["val_cars"]) and one["epoch"] == two["epoch"] == 1


def test_class_weights_by_hand():
    freq = np.array([0.7, 0.2, 0.1, 0.0])
    w = class_weights(freq, "median_frequency")  # median of present = 0.2 -> 0.2/f, then mean 1 over pixels
    raw = np.array([0.2 / 0.7, 1.0, 2.0])
    assert w[:3] == pytest.approx(raw / (raw * freq[:3]).sum())
    assert w[3] == 1.0 and np.allclose(class_weights(freq, "none"), 1.0)
    assert (w[:3] * freq[:3]).sum() == pytest.approx(1.0)


def test_cli_errors_name_the_option(tiny_set, tmp_path, capsys):
    assert cli_main(["train", "keypoints", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no dataset.json" in capsys.readouterr().err
    assert cli_main(["train", "keypoints", "--data", str(tiny_set), "--out", str(tmp_path / "o"),
                     "--size", "32x24"]) == 2
    assert "--size: the car crop is square" in capsys.readouterr().err
    assert cli_main(["train", "keypoints", "--data", str(tiny_set), "--out", str(tmp_path / "o"),
                     "--stage", "1"]) == 2
    assert "--stage" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert cli_main(["train", "keypoints", "--data", str(tiny_set), "--out", str(tmp_path / "o"),
                         "--device", "cuda"]) == 2
        assert "--device cuda: no CUDA GPU" in capsys.readouterr().err


def test_torchrun_two_processes_train_with_ddp_and_rank0_writes(tiny_set, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "app.cli",
           "train", "segmentation", "--stage", "1", "--size", TINY[1], "--data", str(tiny_set), "--out", str(out),
           "--epochs", "1", "--steps-per-epoch", "2", "--batch", "2", "--threads", "1", "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.count("trained segmentation-stage1") == 1  # rank 0 reports for both
    log = _log(out)
    assert [r["event"] for r in log] == ["start", "epoch"]  # rank 0 alone writes
    per_rank = -(-log[0]["train_samples"] // 2)  # DistributedSampler: each rank gets half, rounded up
    assert log[0]["world_size"] == 2 and log[1]["step"] == min(2, -(-per_rank // 2))
    assert load_checkpoint(out / "best.pt")["meta"]["stage"] == 1


# --- eval-perception -------------------------------------------------------------------------


class _Truth:
    """A Perception that answers the labels (optionally with keypoints shifted by ``shift_px``)."""

    def __init__(self, ds, shift_px=0.0):
        self.by_image = {ds[i].image_rgb.tobytes(): ds[i] for i in range(len(ds))}
        self.shift_px, self.closed = shift_px, 0

    def process(self, image_rgb, stamp_s, frame_index):
        s = self.by_image[image_rgb.tobytes()]
        h, w = s.instance_labels.shape
        uv = np.nan_to_num(s.keypoints_px) + self.shift_px
        return Detections(frame_index, stamp_s, (w, h), s.instance_labels, uv, np.ones(len(uv)),
                          timings_ms={"total": 1.0})

    def close(self):
        self.closed += 1


def test_eval_scores_a_perfect_and_a_shifted_perception(tiny_set):
    ds = SyntheticSet(tiny_set)
    result = evaluate_set(tiny_set, lambda on: _Truth(ds), fusion="both")
    assert result["pck"] == 1.0 and result["mean_iou"] == 1.0 and result["pixel_accuracy"] == 1.0
    assert result["sequences"] == 1 and set(result["by_fusion"]) == {"off", "on"}
    assert result["mean_instance_iou"] == 1.0 and result["timings_ms"]["total"]["median"] == 1.0
    cars = ds.car_names()
    assert {c: v["samples"] for c, v in result["per_car"].items()} == {c: cars.count(c) for c in set(cars)}
    assert all(v["mean_part_iou"] == 1.0 for v in result["per_car"].values())
    ratios = result["per_part_area_ratio"]
    assert "wheel" in ratios and all(r["median"] == 1.0 and r["parts"] > 0 for r in ratios.values())
    shifted = evaluate_set(tiny_set, lambda on: _Truth(ds, shift_px=200.0), fusion="off")
    assert shifted["pck"] == 0.0 and shifted["mean_iou"] == 1.0 and set(shifted["by_fusion"]) == {"off"}


def test_sequences_are_grouped_in_frame_order_and_singles_stand_alone():
    recs = [{"sequence": {"id": "a", "frame": 1}}, {}, {"sequence": {"id": "a", "frame": 0}}, {}]
    assert sequences_of(recs) == [[2, 0], [1], [3]]


def test_cli_trains_the_three_networks_and_evaluates_the_cnn_perception(tiny_set, tmp_path):
    weights = tmp_path / "weights"
    for kind, stage in (("keypoints", 2), ("segmentation", 1), ("segmentation", 2)):
        sub = "keypoints" if kind == "keypoints" else f"segmentation-stage{stage}"
        size = TINY[1] if stage == 1 and kind == "segmentation" else TINY[2]
        assert cli_main(["train", kind, "--stage", str(stage), "--data", str(tiny_set), "--out", str(weights / sub),
                         "--size", size, "--epochs", "1", "--steps-per-epoch", "1", "--batch", "2",
                         "--threads", "1", "--quiet"]) == 0
    out = tmp_path / "eval.json"
    assert cli_main(["eval-perception", "--data", str(tiny_set), "--out", str(out), "--weights", str(weights),
                     "--fusion", "both", "--threads", "1"]) == 0
    result = json.loads(out.read_text())
    assert result["samples"] == 8 and result["sequences"] == 1
    for key in ("pck", "mean_iou", "pixel_accuracy"):
        v = result[key]
        assert v is None or 0.0 <= v <= 1.0
    assert set(result["per_class_iou"]) == set(SyntheticSet(tiny_set).category.classes)
    assert set(result["by_fusion"]) == {"off", "on"} and result["networks"]["parts"].endswith("best.pt")


def _weights(ckpt) -> dict:
    """The learnt weights (batch-norm running statistics move in training whatever the learning rate)."""
    return {k: v for k, v in ckpt["state_dict"].items() if not k.endswith(("running_mean", "running_var",
                                                                            "num_batches_tracked"))}


def test_init_fine_tunes_from_a_checkpoint_with_a_fresh_optimiser(tiny_set, tmp_path):
    base = tmp_path / "base"
    train(_cfg(tiny_set, base, fine_skip=True, epochs=2, max_steps_per_epoch=2, lr=5e-3))
    start = load_checkpoint(base / "latest.pt")
    # A learning rate of 1e-8 barely moves the weights: the fine-tuned net must still be the base net
    # (a freshly initialised one differs everywhere).
    ft = tmp_path / "ft"
    summary = train(_cfg(tiny_set, ft, fine_skip=True, init=base / "latest.pt", lr=1e-8, max_steps_per_epoch=1))
    assert summary["epoch"] == 1 and summary["step"] == 1  # its own schedule, from epoch 0
    after = load_checkpoint(ft / "latest.pt")
    theirs, ours = _weights(start), _weights(after)
    assert all(torch.allclose(theirs[k], ours[k], atol=1e-5) for k in theirs)
    assert after["meta"]["init"]["path"] == str(base / "latest.pt") and after["meta"]["init"]["epoch"] == 2
    assert after["meta"]["train_config"]["init"] == str(base / "latest.pt")
    assert _log(ft)[0]["init"]["path"] == str(base / "latest.pt")
    assert len(after["meta"]["resume"]["optimizer"]["state"]) > 0
    fresh = tmp_path / "fresh"
    train(_cfg(tiny_set, fresh, fine_skip=True, lr=1e-8, max_steps_per_epoch=1))
    other = _weights(load_checkpoint(fresh / "latest.pt"))
    assert not all(torch.allclose(theirs[k], other[k], atol=1e-5) for k in theirs)
    # resuming the fine-tune keeps what it was fine-tuned from
    train(_cfg(tiny_set, ft, fine_skip=True, init=base / "latest.pt", resume=True, epochs=2, max_steps_per_epoch=1))
    assert load_checkpoint(ft / "latest.pt")["meta"]["init"]["path"] == str(base / "latest.pt")


def test_init_of_a_narrower_segmenter_widens_it_to_the_same_outputs(tiny_set, tmp_path):
    base = tmp_path / "base"
    train(_cfg(tiny_set, base, fine_skip=True, epochs=1, max_steps_per_epoch=2, lr=5e-3))
    wide = tmp_path / "wide"
    train(_cfg(tiny_set, wide, fine_skip=True, width=96, stem_channels=24, init=base / "latest.pt", lr=1e-9,
               max_steps_per_epoch=1))
    narrow, widened = (load_checkpoint(d / "latest.pt") for d in (base, wide))
    assert widened["meta"]["net_options"] == {"fine_skip": True, "width": 96, "stem_channels": 24}
    assert widened["meta"]["init"]["widened_from"] == {"fine_skip": True}
    a, b = model_from_checkpoint(narrow), model_from_checkpoint(widened)  # eval mode: running statistics
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():  # a step at lr 1e-9 moves the BN statistics only: same arg-max almost everywhere
        assert (a(x).argmax(1) == b(x).argmax(1)).float().mean() > 0.95
    with pytest.raises(ValueError, match=r"cannot widen it .*can only grow"):
        train(_cfg(tiny_set, tmp_path / "narrower", fine_skip=True, width=32, init=wide / "latest.pt",
                   max_steps_per_epoch=1))


def test_init_refuses_a_checkpoint_of_another_network_naming_the_file(tiny_set, tmp_path, capsys):
    base = tmp_path / "base"
    train(_cfg(tiny_set, base, max_steps_per_epoch=1))  # lite stage 2, no fine skip
    ckpt = base / "latest.pt"
    with pytest.raises(ValueError, match=rf"--init {ckpt}: .*net_options {{}} \(this run: {{'fine_skip': True}}\)"):
        train(_cfg(tiny_set, tmp_path / "a", fine_skip=True, init=ckpt, max_steps_per_epoch=1))
    with pytest.raises(ValueError, match=r"kind 'segmentation' \(this run: 'keypoints'\)"):
        train(_cfg(tiny_set, tmp_path / "b", kind="keypoints", init=ckpt, max_steps_per_epoch=1))
    with pytest.raises(ValueError, match=r"stage 2 \(this run: 1\)"):
        train(_cfg(tiny_set, tmp_path / "c", stage=1, init=ckpt, max_steps_per_epoch=1))
    assert cli_main(["train", "segmentation", "--data", str(tiny_set), "--out", str(tmp_path / "d"),
                     "--init", str(tmp_path / "none.pt")]) == 2
    assert f"--init: {tmp_path / 'none.pt'}: checkpoint not found" in capsys.readouterr().err
    assert not (tmp_path / "a" / "latest.pt").exists()
