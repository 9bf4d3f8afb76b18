"""The model card's network section, including a fine-tune's starting point."""

from __future__ import annotations

import json

from perception.models import build_keypoint_net, save_checkpoint
from perception.train.card import network_section

import pytest

pytestmark = pytest.mark.slow


def test_a_fine_tuned_network_names_its_start_its_selection_and_both_trainings(tmp_path):
    folder = tmp_path / "segmentation-stage2"
    folder.mkdir()
    meta = {"stage": 2, "epoch": 10, "command": "mavinspect train ... --init A.pt",
            "metrics": {"val_loss": 0.0885}, "selected": "epoch 10: lowest val_loss",
            "init": {"path": "A.pt", "epoch": 24, "command": "mavinspect train ... --epochs 28"}}
    save_checkpoint(folder / "best.pt", build_keypoint_net("lite", 3), arch="lite", kind="keypoints",
                    names=["a", "b", "c"], input_size=(128, 128), meta=meta)
    epoch = lambda s: json.dumps({"event": "epoch", "seconds": s}) + "\n"  # noqa: E731
    (folder / "log.jsonl").write_text(epoch(60.0) * 2)
    (folder / "log_init.jsonl").write_text(epoch(120.0) * 3)
    text = "\n".join(network_section(folder))
    assert "training time: 2.0 min over 2 epoch(s)" in text and "val_loss 0.08" in text
    assert "- selected: epoch 10: lowest val_loss" in text
    assert "fine-tuned from `A.pt` (epoch 24), itself trained by `mavinspect train ... --epochs 28`" in text
    assert "that training: 6.0 min over 3 epoch(s) (`log_init.jsonl`)" in text
    (folder / "log_init.jsonl").unlink()
    assert "that training" not in "\n".join(network_section(folder))


def test_a_chain_of_fine_tunes_is_listed_back_to_the_first_training(tmp_path):
    from perception.train.card import init_lines

    first = {"path": "a/best.pt", "epoch": 24, "command": "mavinspect train A"}
    second = {"path": "b/best.pt", "epoch": 8, "command": "mavinspect train B --init a/best.pt", "init": first}
    third = {"path": "c/best.pt", "epoch": 13, "command": "mavinspect train C --init b/best.pt", "init": second}
    (tmp_path / "log_init2.jsonl").write_text('{"event": "epoch", "seconds": 120}\n' * 8)
    lines = init_lines(tmp_path, third)
    assert [line.split("`")[1] for line in lines if "trained by" in line] == ["c/best.pt", "b/best.pt", "a/best.pt"]
    assert lines[0].startswith("- fine-tuned from `c/best.pt` (epoch 13)")
    assert "- that training: 16.0 min over 8 epoch(s) (`log_init2.jsonl`)" in lines
    loop = {"path": "x/best.pt", "epoch": 1, "command": "x"}
    loop["init"] = loop
    assert len(init_lines(tmp_path, loop)) == 1  # a checkpoint naming itself is listed once


def test_a_data_line_gives_the_command_the_seed_and_the_camera_tilt(tmp_path):
    from perception.train.card import dataset_line

    info = {"command": "mavinspect dataset synth --count 10 --seed 4", "written": 10, "seed": 4,
            "camera": {"tilt_deg": 20.0, "mount": "stabilised"}}
    (tmp_path / "dataset.json").write_text(json.dumps(info))
    line = dataset_line(tmp_path)
    assert line.startswith("`mavinspect dataset synth --count 10 --seed 4` (10 images, seed 4, camera tilt 20 deg;")
    assert "(no longer on this machine)" in dataset_line(tmp_path / "gone")
    held_out = dataset_line(tmp_path, held_out=True)  # an evaluation set: its cars are the evaluation cars
    assert held_out.endswith("camera tilt 20 deg)") and "never in it" not in held_out


def test_a_result_names_the_camera_tilt_its_data_was_rendered_with(tmp_path):
    from perception.train.card import results_section

    data = tmp_path / "eval_cars"
    data.mkdir()
    (data / "dataset.json").write_text(json.dumps({"command": "mavinspect dataset synth --seed 101", "written": 3,
                                                   "seed": 101, "camera": {"tilt_deg": 20.0}}))
    result = tmp_path / "eval.json"
    result.write_text(json.dumps({"data": str(data), "pck": 0.96789}))
    lines = results_section("held-out evaluation", result, ("data", "pck"))
    assert "- rendered by: `mavinspect dataset synth --seed 101` (3 images, seed 101, camera tilt 20 deg)" in lines
    assert "- pck: 0.9679" in lines
