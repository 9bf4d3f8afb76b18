"""Replay of a recorded flight (app/replay.py) and `mavinspect replay`.

The run folders are real: :func:`record_flight` flies the mission on the
simulator in lockstep with oracle perception (a minimal runner, as
tests/test_mission_sim.py, that writes the run-folder contract with
app/runlog.RunFolder and records the video), suv_a's front side at 320x240,
10 Hz. test_report.py builds its report from the same recordings.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.lockstep import act, restrict_sides, velocity_setpoint
from app.mission_tick import HullLog
from app.oracle_truth import SimWorldTruth
from app.report_data import RunFolderError
from app.replay import replay_run
from app.runlog import RunFolder
from app.video import Frame
from config import load_sim_config, replace_from_dict
from config.category import car_category
from control.geometry import PinholeCamera, quat_to_R, yaw_of
from control.types import PoseNed
from mission.machine import Mission
from mission.observation import Action, MaskMeasurement, Observation, VehicleStatus
from mission.plan import load_mission
from mission.wiring import controllers_from_control
from perception.oracle import OraclePerception
from sitl.truth_stream import render_truth
from sitl.types import FlightMode, LandedState
from sitl.world import SimWorld

MISSION_DT_S = 0.05
SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0, "rate_hz": 10.0}
START = (7.0, 0.5, float(np.pi))


def _truth_score(world, frame, part: str, target_pct: float, camera) -> dict:
    labels, _, _ = render_truth(world, frame.T_world_cam)
    m = MaskMeasurement.of(labels == car_category().instance_id(part), camera)
    if m is None:
        return {"visible": False, "area_pct": None, "centroid_offset": None, "converged": False}
    offset = m.centroid_offset_pct / 100.0
    return {"visible": True, "area_pct": m.area_pct, "centroid_offset": offset,
            "converged": bool(offset <= 0.10 and abs(m.area_pct - target_pct) <= 0.25 * target_pct)}


def record_flight(out: Path, car: str = "suv_a", sides=("front",), max_s: float = 60.0, seed: int = 1,
                  cut_at_s: float | None = None) -> Path:
    """Fly the mission and write a run folder; ``cut_at_s`` stops as a killed run would (no finish)."""
    sim = replace_from_dict(load_sim_config(), {"camera": SMALL_CAMERA})
    world = SimWorld(sim, car, start=START, seed=seed)
    truth = SimWorldTruth(world)
    oracle = OraclePerception(truth, car_category())
    camera = PinholeCamera.from_config(sim.camera)
    plan, cfg = load_mission()
    plan = restrict_sides(plan, sides)
    mission = Mission(plan, cfg, camera, controllers_from_control(camera, sim.camera), seed=seed)
    config = {"sim": sim, "start": START, "mission_dt_s": MISSION_DT_S,
              "mission": {"plan": {"category_file": plan.category_file, "template_file": plan.template_file,
                                   "sides": plan.sides}, "config": cfg},
              "perception": {"kind": "oracle", "noise": {}}}
    run = RunFolder(out, mode="lockstep", car=car, seed=seed, perception="oracle", config=config, argv=["test"])
    run.open_video(sim.camera.rate_hz, (camera.width_px, camera.height_px))
    port, history, det, det_frame, det_pose, command, next_s = world.port, {}, None, None, None, None, 0.0
    clearance, hulls, targets = np.inf, HullLog(), {p.name: p.area_pct for s in plan.sides for p in s.parts}
    scores: dict[str, dict] = {}
    while world.time_s < max_s:
        world.step()
        now, tel = world.time_s, port.telemetry()
        pose = PoseNed(*tel.position_m, yaw_of(quat_to_R(tel.attitude_quat_wxyz)))
        history[round(now, 6)] = pose
        for f in truth.poll_frames():
            run.video.write(Frame(f.rgb, f.stamp_s, f.index))
            det, det_frame = oracle.process(f.rgb, f.stamp_s, f.index), f
            det_pose = history[min(history, key=lambda k: abs(k - f.stamp_s))]
        for k in sorted(history)[:-100]:
            del history[k]
        for e in world.pop_events():
            run.event({"t_s": e.time_s, "kind": e.kind, **e.detail})
        if command is not None:
            port.offboard_setpoint(now, velocity_setpoint(command))
        if now + 1e-9 < next_s:
            continue
        if cut_at_s is not None and now >= cut_at_s:
            return out  # killed: run.json stays complete=false, no summary
        next_s += MISSION_DT_S
        vehicle = VehicleStatus(tel.armed, tel.landed_state not in (LandedState.ON_GROUND, LandedState.UNDEFINED),
                                tel.mode == FlightMode.OFFBOARD, tel.battery_remaining_pct)
        out_ = mission.step(Observation(now, pose, det, det_pose if det is not None else None, vehicle))
        clearance = min(clearance, world.clearance_m())
        for e in out_.events:
            run.event({"t_s": e.time_s, **e.as_dict()})
        hull_event = hulls.update(now, out_)  # the runners' own hull log (app/mission_tick.py)
        if hull_event is not None:
            run.event(hull_event)
        if out_.action is Action.CAPTURE:
            part = out_.part
            m = mission.last_part_measurement
            scores[part] = _truth_score(world, det_frame, part, targets[part], camera)
            run.capture(part, det_frame.rgb, det.mask_of(car_category().instance_id(part)),
                        {"t_s": now, "frame_index": det.frame_index, "pose": pose,
                         "area_pct": m.area_pct, "centroid_offset": m.centroid_offset_pct / 100.0,
                         "area_target_pct": targets[part], "truth": scores[part]})
        cmd = None if out_.command is None else out_.command.as_array()
        tr = world.vehicle.truth()
        run.tick({"t_s": now, "state": out_.state, "part": out_.part,
                  "pose_ned": [pose.north_m, pose.east_m, pose.down_m, pose.yaw_rad],
                  "truth_ned": [*tr.position_m, yaw_of(tr.R_world_body)], "cmd": cmd, "cmd_raw": cmd,
                  "feature_error": out_.feature_error, "clearance_m": world.clearance_m(), "safety": [],
                  "frame_index": None if det is None else det.frame_index,
                  "frame_stamp_s": None if det is None else det.stamp_s,
                  "vehicle": dataclasses.asdict(vehicle)})
        act(port, out_.action, now, cfg.takeoff.altitude_m, out_.command)
        offboard = tel.mode == FlightMode.OFFBOARD or out_.action is Action.START_OFFBOARD
        command = out_.command if offboard and out_.command is not None else None
        if out_.finished:
            break
    parts = [{"name": n, "converged": scores.get(n, {}).get("converged", False), "converged_source": "truth",
              "area_pct": scores.get(n, {}).get("area_pct"), "area_target_pct": a,
              "centroid_offset": scores.get(n, {}).get("centroid_offset"),
              "image": next((c["image"] for c in run.captures if c["part"] == n), None)} for n, a in targets.items()]
    outcome = "completed" if mission.state == "LAND" and not mission.abort_reason else f"aborted: {mission.abort_reason}"
    run.write_summary({"outcome": outcome, "duration_s": world.time_s, "collisions": world.collision_count,
                       "min_clearance_m": clearance, "parts": parts, "mission_time_s": world.time_s,
                       "time_per_state_s": {}, "setpoint_gap_p99_ms": None})
    run.finish(outcome)
    return out


_RECORDED: dict[tuple, Path] = {}


def recorded_copy(out: Path, **kwargs) -> Path:
    """``record_flight(out, **kwargs)``, flown once per test process and copied after (lockstep runs are
    deterministic, so a copy is the same run; test_report.py and this file share it)."""
    key = tuple(sorted(kwargs.items()))
    if key not in _RECORDED or not _RECORDED[key].is_dir():
        _RECORDED[key] = record_flight(out, **kwargs)
        return out
    shutil.copytree(_RECORDED[key], out)
    return out


@pytest.fixture(scope="session")
def recorded_front(tmp_path_factory) -> Path:
    """suv_a's front (two headlights) flown to the landing, with video."""
    return recorded_copy(tmp_path_factory.mktemp("runs") / "front")


def _copy(src: Path, dst: Path, strip=()) -> Path:
    shutil.copytree(src, dst)
    if strip:
        ticks = [json.loads(l) for l in (dst / "ticks.jsonl").read_text().splitlines()]
        (dst / "ticks.jsonl").write_text("".join(
            json.dumps({k: v for k, v in t.items() if k not in strip}) + "\n" for t in ticks))
    for f in ("replay.json", "report.html"):
        (dst / f).unlink(missing_ok=True)
    return dst


def test_replay_with_the_recorded_frame_pairing_reproduces_the_flight(recorded_front, tmp_path):
    result = replay_run(recorded_front, perception="oracle", out_dir=tmp_path)
    assert result["ticks"] > 300
    assert result["frame_source"] == "ticks.frame_index" and result["vehicle_source"] == "ticks.vehicle"
    assert result["state_agreement"] >= 0.95
    assert result["replayed_captures"] == result["recorded_captures"] == ["headlight_l", "headlight_r"]
    assert json.loads((tmp_path / "replay.json").read_text())["ticks"] == result["ticks"]


def test_replay_without_pairing_fields_infers_them_and_still_agrees(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run", strip=("frame_index", "vehicle"))
    result = replay_run(run, perception="oracle")
    assert result["frame_source"] == "stamps" and result["vehicle_source"] == "inferred"
    assert result["state_agreement"] >= 0.95
    assert (run / "replay.json").is_file()


def test_a_perturbed_recording_is_reported_as_divergent(recorded_front, tmp_path):
    """Shift the recorded odometry by 1.5 m east after induction: the replayed PBVS must diverge."""
    run = _copy(recorded_front, tmp_path / "run")
    lines = [json.loads(l) for l in (run / "ticks.jsonl").read_text().splitlines()]
    t_induced = next(t["t_s"] for t in lines if t["state"] == "SIDE_PBVS")
    for t in lines:
        if t["t_s"] > t_induced:
            t["pose_ned"][1] += 1.5
    (run / "ticks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in lines))
    result = replay_run(run, perception="oracle")
    assert result["first_divergence"] is not None
    assert result["first_divergence"]["t_s"] > t_induced
    assert result["command_max_abs_diff"][1] > 0.1


def test_frames_on_another_clock_replay_by_index_and_recorded_stamp(recorded_front, tmp_path):
    """A real-time runner maps the source's stamps onto its own clock: with each tick's frame_index and
    frame_stamp_s the replay does not depend on the video's clock; without frame_stamp_s it does."""
    run = _copy(recorded_front, tmp_path / "run")
    sidecar = run / "video.frames.jsonl"
    frames = [json.loads(line) for line in sidecar.read_text().splitlines()]
    sidecar.write_text("".join(json.dumps({**f, "stamp_s": f["stamp_s"] + 100.0}) + "\n" for f in frames))
    assert replay_run(run, perception="oracle")["state_agreement"] == 1.0
    run2 = _copy(run, tmp_path / "run2", strip=("frame_stamp_s",))
    assert replay_run(run2, perception="oracle")["state_agreement"] < 0.9


def test_oracle_replay_needs_recorded_truth(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run", strip=("truth_ned",))
    with pytest.raises(RunFolderError, match="truth_ned"):
        replay_run(run, perception="oracle")


def test_missing_video_is_named(recorded_front, tmp_path):
    run = _copy(recorded_front, tmp_path / "run")
    (run / "video.avi").unlink()
    with pytest.raises(RunFolderError, match="video.avi"):
        replay_run(run, perception="oracle")


def test_cli_replay_prints_a_summary_and_names_bad_folders(recorded_front, tmp_path, capsys):
    assert main(["replay", str(recorded_front), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "state agreement" in out and (tmp_path / "replay.json").is_file()
    assert main(["replay", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'untrained'}\n")
    assert main(["replay", str(recorded_front), "--perception", "cnn", "--perception-config", str(cfg),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no trained weights" in err and str(tmp_path / "untrained") in err


def test_replay_with_other_oracle_noise_says_so_and_diverges(recorded_front, tmp_path, capsys):
    """--oracle-drop 1: the same frames, but the oracle detects nothing, so nothing is captured."""
    assert main(["replay", str(recorded_front), "--out", str(tmp_path), "--oracle-drop", "1"]) == 0
    assert "the oracle's noise was changed" in capsys.readouterr().out
    result = json.loads((tmp_path / "replay.json").read_text())
    assert result["noise_overrides"] == {"drop_prob": 1.0}
    assert result["recorded_captures"] == ["headlight_l", "headlight_r"] and result["replayed_captures"] == []
    assert result["first_divergence"] is not None


def _logged(plan, cfg) -> dict:
    from app.runlog import to_jsonable

    return to_jsonable({"plan": plan, "config": cfg})


def test_the_mission_is_rebuilt_from_either_runners_config_layout():
    """app/lockstep.py logs mission.plan + mission.config; app/mission_cmd.py mission_plan + mission."""
    from app.replay import mission_of

    plan, cfg = load_mission()
    plan = dataclasses.replace(plan, sides=tuple(dataclasses.replace(s, parts=s.parts[:1]) for s in plan.sides))
    cfg = dataclasses.replace(cfg, capture=dataclasses.replace(cfg.capture, hold_s=1.25))
    logged = _logged(plan, cfg)
    for layout in ({"mission": logged}, {"mission_plan": logged["plan"], "mission": logged["config"]}):
        p, c = mission_of(layout, "config.yaml")
        assert [len(s.parts) for s in p.sides] == [len(s.parts) for s in plan.sides]
        assert c.capture.hold_s == 1.25 and p.category is not None
    bad = {"mission": {**logged, "plan": {**logged["plan"], "sides": logged["plan"]["sides"][:1]}}}
    with pytest.raises(RunFolderError, match="config.yaml: mission: .*sides"):
        mission_of(bad, "config.yaml")
