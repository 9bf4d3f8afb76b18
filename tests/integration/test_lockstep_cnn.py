"""Lockstep runs with the CNN: the real-time worker's frame policy on simulated time."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from app.cli.cli import main
from app.evaluation.eval import format_table, run_eval
from app.drivers.lockstep import CNN_SPHERE_CLEARANCE_M, CnnOptions
from app.drivers.lockstep_perception import EveryFrame, WorkerEmulation

pytestmark = pytest.mark.slow


class Recorder:
    def __init__(self):
        self.seen = []

    def process(self, rgb, stamp_s, index):
        self.seen.append(index)
        return f"det{index}"

    def available_at_s(self, stamp_s):
        return stamp_s + 0.01


def frames(n, rate_hz=30.0):
    return [SimpleNamespace(rgb=None, stamp_s=i / rate_hz, index=i) for i in range(n)]


def test_the_worker_takes_the_newest_frame_when_free_and_drops_the_rest():
    w = WorkerEmulation(Recorder(), latency_s=0.09)
    out = []
    for f in frames(30):  # one second; the runner steps at 4 ms, a frame arrives every 33 ms
        w.offer(f)
        for t in np.arange(f.stamp_s, f.stamp_s + 1 / 30 - 1e-9, 0.004):
            out += [(round(a, 3), det) for a, det, _ in w.ready(float(t))]
    seen = w.perception.seen
    # frame 0 at 0 s keeps it busy to 0.09 s, when frame 2 (0.067 s) is the newest: frame 1 was replaced
    assert seen[:4] == [0, 2, 5, 8]
    assert out[0] == (0.09, "det0") and out[1][1] == "det2" and out[1][0] == pytest.approx(0.18, abs=0.005)
    assert w.frames_processed == len(seen) and w.frames_dropped == 30 - len(seen) - (w.waiting is not None)
    with pytest.raises(ValueError, match="latency_s"):
        WorkerEmulation(Recorder(), latency_s=0.0)


def test_the_oracle_sees_every_frame_after_its_latency_and_the_cameras():
    e = EveryFrame(Recorder(), extra_latency_s=0.04)
    for f in frames(3):
        e.offer(f)
    assert [(round(a, 3), d) for a, d, _ in e.ready(0.0)] == [(0.05, "det0"), (0.083, "det1"), (0.117, "det2")]
    assert e.ready(1.0) == [] and e.frames_processed == 3 and e.frames_dropped == 0


def test_eval_flies_the_trained_networks_in_lockstep(tmp_path):
    tiny = {"width_px": 160, "height_px": 120, "fx_px": 80.0, "fy_px": 80.0, "cx_px": 80.0, "cy_px": 60.0,
            "rate_hz": 10.0}
    summary = run_eval(tmp_path / "ev", cars=["suv_a"], seeds=[0], jobs=1, sides=("front",), camera=tiny,
                       max_time_s=6.0, echo=lambda s: None, perception="cnn",
                       cnn=CnnOptions(threads=1, latency_s=0.2))
    run = summary["runs"][0]
    assert summary["perception"] == "cnn" and summary["cnn"]["latency_s"] == 0.2
    assert summary["oracle_noise"] is None and "perception: cnn" in format_table(summary)
    # a 10 Hz camera, 200 ms per frame: every second frame (the first arrives after the camera's latency)
    assert 25 <= run["frames_processed"] <= 30 and run["frames_dropped"] >= run["frames_processed"] - 2
    meta = json.loads((tmp_path / "ev" / "suv_a-s0" / "run.json").read_text())
    assert meta["perception"] == "cnn" and meta["mode"] == "lockstep"
    config = (tmp_path / "ev" / "suv_a-s0" / "config.yaml").read_text()
    assert f"min_clearance_m: {CNN_SPHERE_CLEARANCE_M}" in config  # the CNN's wider margin to the hull


def test_cnn_options_are_refused_for_the_oracle(capsys, tmp_path):
    assert main(["eval", "--out", str(tmp_path / "x"), "--fusion", "on"]) == 2
    assert "--fusion: only with --perception cnn" in capsys.readouterr().err
    assert main(["eval", "--out", str(tmp_path / "x"), "--perception", "cnn", "--cnn-latency-ms", "0"]) == 2
    assert "--cnn-latency-ms: must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_oracle_reads_no_pixels_so_a_lockstep_oracle_run_renders_only_what_it_saves():
    from app.drivers.lockstep_perception import _pixels
    from perception.oracle import OraclePerception
    from sitl.physics.world import CameraFrame

    f = CameraFrame(0, 0.0, None, None, render=lambda: 1 / 0, shape=(4, 6, 3))
    blank = _pixels(f, OraclePerception.__new__(OraclePerception))
    assert blank.shape == (4, 6, 3) and not f.rendered and blank.strides == (0, 0, 0)
    assert OraclePerception.reads_pixels is False
