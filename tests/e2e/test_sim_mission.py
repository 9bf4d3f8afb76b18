"""``mavinspect sim`` end to end, as a user runs it: a simulator child process, MAVSDK over UDP,
the MJPEG stream, oracle perception in the worker, the run folder. The front side only (two
headlights; seed 6 starts in front of the car) keeps it short; the whole car is the same code for longer.
Also: the clear refusals (CNN without weights, the oracle on a real drone) and Ctrl-C mid-flight.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from app.report.runlog import read_jsonl, read_run
from config import config_path

ROOT = Path(__file__).resolve().parents[2]


def front_only_mission(tmp_path: Path) -> Path:
    doc = yaml.safe_load(config_path("missions/car_inspection.yaml").read_text())
    for side in doc["sides"]:
        if side["name"] != "front":
            side["parts"] = []
    path = tmp_path / "front_only.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def mavinspect(*args, timeout_s=240.0, **popen):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "app.cli", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **popen)


def no_child_left(run_dir: Path) -> bool:
    """The simulator child (its command line names the run folder) has exited."""
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    return not any("sim serve" in line and str(run_dir) in line for line in out.splitlines())


@pytest.fixture(scope="module")
def front_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sim")
    run_dir = tmp / "run"
    p = mavinspect("sim", "--car", "suv_a", "--seed", "6", "--mission", str(front_only_mission(tmp)),
                   "--out", str(run_dir))
    out, _ = p.communicate(timeout=240)
    return p.returncode, out, run_dir


def test_the_front_of_a_car_is_inspected_in_real_time_and_the_run_folder_is_complete(front_run):
    code, out, run_dir = front_run
    run = read_run(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert run["complete"] and run["mode"] == "realtime" and run["outcome"] == summary["outcome"], out
    assert summary["outcome"] == "completed" and code == 0, out
    parts = {p["name"]: p for p in summary["parts"]}
    assert len(parts) == 2 and all(p["image"] and (run_dir / p["image"]).is_file() for p in parts.values()), out
    assert all(p["converged_source"] == "simulator" for p in parts.values())
    assert sum(p["converged"] for p in parts.values()) >= 1, parts  # oracle, real time, a shared machine
    assert summary["collisions"] == 0 and summary["min_clearance_m"] > 0.0
    assert summary["setpoint_gap_p99_ms"] is not None and summary["setpoint_gap_p99_ms"] < 1000.0
    assert summary["frames_processed"] > 100 and summary["time_per_state_s"]["PART_IBVS"] > 0
    for name in ("config.yaml", "events.jsonl", "ticks.jsonl", "video.avi", "video.frames.jsonl", "report.html"):
        assert (run_dir / name).is_file(), name
    events = read_jsonl(run_dir / "events.jsonl")
    assert any(e.get("source") == "simulator" and e["kind"] == "armed" for e in events)  # the child's truth events
    assert [e["part"] for e in events if e["kind"] == "part_captured"] == ["headlight_l", "headlight_r"]
    ticks = read_jsonl(run_dir / "ticks.jsonl")
    assert ticks and {"t_s", "state", "pose_ned", "truth_ned", "cmd", "cmd_raw", "safety",
                      "frame_index", "frame_stamp_s", "pose_at_capture", "vehicle"} <= set(ticks[0])
    assert any(t["truth_ned"] is not None and t["clearance_m"] is not None for t in ticks)
    assert "parts converged" in out and no_child_left(run_dir)


UNTRAINED = "config/does-not-exist.yaml"  # replaced per test by a perception YAML with no weights


@pytest.mark.parametrize("args, message", [
    (("sim", "--perception", "cnn", "--perception-config", UNTRAINED), "no trained weights"),
    (("fly", "--video", "udp://127.0.0.1:5600", "--perception-config", UNTRAINED), "no trained weights"),
    (("sim", "--perception", "cnn", "--perception-config", "nowhere.yaml"), "nowhere.yaml"),
    (("fly", "--video", "udp://127.0.0.1:5600", "--perception", "oracle"), "exists only under `mavinspect sim`"),
])
def test_unavailable_perception_is_refused_clearly_before_anything_starts(tmp_path, args, message):
    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'untrained'}\n")
    args = tuple(str(cfg) if a == UNTRAINED else a for a in args)
    p = mavinspect(*args, "--out", str(tmp_path / "run"))
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and message in out and "Traceback" not in out, out
    assert not (tmp_path / "run").exists()


def test_ctrl_c_mid_flight_lands_and_closes_the_run(tmp_path):
    run_dir = tmp_path / "run"
    p = mavinspect("sim", "--car", "sedan", "--seed", "2", "--out", str(run_dir))
    ticks = run_dir / "ticks.jsonl"
    end = time.monotonic() + 90.0
    while time.monotonic() < end and p.poll() is None:
        if ticks.exists() and any(json.loads(line)["state"] == "STEREO_INIT"
                                  for line in ticks.read_text().splitlines()[-5:] if line.strip()):
            break
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    run = read_run(run_dir)
    assert run["complete"] and run["outcome"] == "aborted: operator abort (SIGINT)", out
    assert p.returncode == 1
    events = read_jsonl(run_dir / "events.jsonl")
    emergency = next(i for i, e in enumerate(events) if e["kind"] == "emergency")
    actions = [e["action"] for e in events[emergency:] if e["kind"] == "action"]
    assert actions == ["hold", "land"], actions  # after hovering: stop offboard (PX4: Hold), land
    modes = [e["mode"] for e in events[emergency:] if e["kind"] == "flight_mode"]
    assert "land" in modes and "offboard" not in modes[modes.index("land"):], modes
    assert no_child_left(run_dir)


def test_fly_config_is_typed_and_a_bad_key_names_the_file(tmp_path):
    from app.cli.mission_cmd import load_fly_config
    from config import ConfigError

    good = tmp_path / "drone.yaml"
    good.write_text("camera: {width_px: 1280, height_px: 720, fx_px: 900.0, fy_px: 900.0, cx_px: 640.0,"
                    " cy_px: 360.0, tilt_deg: 15.0}\nsafety: {drone_radius_m: 0.25, min_clearance_m: 0.3}\n"
                    "runner: {setpoint_hz: 30.0}\n")
    cfg = load_fly_config(good)
    assert cfg.camera.width_px == 1280 and cfg.safety.drone_radius_m == 0.25 and cfg.runner.setpoint_hz == 30.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("safety: {min_clearence_m: 0.3}\n")
    with pytest.raises(ConfigError, match="bad.yaml.*min_clearence_m"):
        load_fly_config(bad)
