"""Replay a recorded run offline: the same tick core (mission and safety filter) fed the same inputs,
compared tick by tick.

``replay_run(run_dir, perception="oracle", out_dir=None) -> dict`` rebuilds the
mission from the run's ``config.yaml``, reads the recorded frames
(``video.avi`` + ``video.frames.jsonl`` through app/video/recording.RecordedVideoSource)
and runs perception on every frame in order, as the lockstep runner does. Each
recorded tick of ``ticks.jsonl`` becomes a :class:`TickInput` of the tick core every driver runs
(app/drivers/tick_core.py), with the safety filter the run logged (``safety``, or ``fly.safety``): the
telemetry the core read (``pose_ned``, and ``telemetry``: the odometry's velocity, the fresh ranges,
landed), the detections of the frame the runner gave
(``frame_index`` when the tick records it, with ``frame_stamp_s``, the
detections' stamp on the runner's clock, when recorded; else the newest frame
available by its stamp plus the camera and perception latency, which is what
the lockstep runner gives), paired with the odometry at
that frame's capture stamp (``pose_at_capture`` when recorded, else
interpolated between ticks: docs/design.md "Pitfalls"), and the vehicle status
(``vehicle`` when recorded, else inferred: in air above 0.15 m of odometry
altitude, offboard while the recorded state is flown in offboard, operator
abort at a recorded "operator abort"). Replayed and recorded states, parts and
commands (``cmd_raw``, the mission's own, and ``cmd``, after the safety filter) are
compared (app/drivers/replay_compare.py), and ``replay.json`` says where they agree
and where they diverge.

Oracle perception needs the truth, which is not in the video: its labels and
keypoints are re-rendered on the simulator's car at the camera pose of the
recorded ``truth_ned`` at each frame's stamp (the camera mount of the run's
sim config). A run without ``truth_ned`` (a real flight) cannot be replayed
with the oracle, and says so.

Fidelity: a lockstep run (app/drivers/lockstep.py) replays exactly (measured: every
state and command equal). A real-time run replays exactly only when its ticks
log ``frame_index`` and ``frame_stamp_s`` (which frame the mission was given,
and its stamp on the runner's clock) and ideally ``vehicle``; without them the
frames are paired by their source stamps, which are on another clock and
arrive after a variable inference time, and ``replay.json`` notes that.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import tempfile
from pathlib import Path

import yaml

from config import from_dict
from config.schema import SimConfig
from control.geometry import PinholeCamera
from control.safety import SafetyConfig, SafetyFilter
from control.types import PoseNed
from mission import Mission, VehicleStatus, load_mission
from mission.jobs import RecordedTakes
from mission.states import build_state_table
from mission.wiring import controllers_from_control, mount_pose_fn
from perception.oracle import GroundTruth, OracleNoise, OraclePerception

from app.video.recording import RecordedVideoSource, sidecar_path
from app.drivers.replay_compare import compare, replay_notes
from app.drivers.pose_history import PoseHistory
from app.drivers.tick_core import TICK_HZ, TickCore, TickInput
from app.links.telemetry import LinkFlightMode, VehicleTelemetry
from app.report.report_data import (RunFolderError, load_run, logged_mission_config, logged_plan,
                                    truth_origin_ne)

PERCEPTIONS = ("oracle", "cnn")
REPLAY_JSON = "replay.json"
IN_AIR_ALTITUDE_M = 0.15


# --- the run's configuration ---------------------------------------------------------------


def _read_config(run_dir: Path) -> dict:
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise RunFolderError(path, "not found (replay rebuilds the mission and camera from it)")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise RunFolderError(path, f"malformed YAML: {exc}") from None
    if not isinstance(data, dict):
        raise RunFolderError(path, "expected a mapping at the top level")
    return data


def sim_config_of(cfg: dict, source: str) -> SimConfig:
    """The run's simulator config (``sim``), or the shipped defaults when the run did not log it."""
    return from_dict(SimConfig, cfg.get("sim") or {}, source=source, key="sim")


def mission_of(cfg: dict, source: str):
    """(plan, mission config) from the logged plan and MissionConfig (see app.report.report_data), or the
    logged ``mission.file``, or the shipped mission."""
    plan, mcfg = logged_plan(cfg), logged_mission_config(cfg)
    if plan is not None:
        doc = {k: plan[k] for k in ("category_file", "template_file", "sides") if k in plan}
        if mcfg is not None:
            doc["config"] = mcfg
        with tempfile.TemporaryDirectory(prefix="replay-mission-") as tmp:  # nothing beside it to resolve
            path = Path(tmp) / "mission.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
            try:
                return load_mission(path)
            except ValueError as exc:
                raise RunFolderError(source, f"mission: {exc}") from None
    m = cfg.get("mission")
    if isinstance(m, dict) and m.get("file"):
        return load_mission(m["file"])
    return load_mission()


def safety_of(cfg: dict, source: str) -> SafetyConfig:
    """The safety filter's config the run flew with: ``safety`` (lockstep, ``mavinspect sim``) or
    ``fly.safety`` (``mavinspect fly``); the defaults when the run did not log one."""
    key, safety = "safety", cfg.get("safety")
    if not isinstance(safety, dict):
        fly = cfg.get("fly")
        key, safety = "fly.safety", fly.get("safety") if isinstance(fly, dict) else None
    return from_dict(SafetyConfig, safety or {}, source=source, key=key)


def noise_of(cfg: dict, run: dict, source: str) -> OracleNoise:
    """The oracle's noise: ``perception.noise_effective`` when logged, else ``perception.noise`` with,
    for lockstep runs, the run's seed (app/drivers/lockstep.py seeds the oracle's noise with it)."""
    p = cfg.get("perception") or {}
    p = p if isinstance(p, dict) else {}
    if isinstance(p.get("noise_effective"), dict):
        return from_dict(OracleNoise, p["noise_effective"], source=source, key="perception.noise_effective")
    noise = from_dict(OracleNoise, p.get("noise") or {}, source=source, key="perception.noise")
    if run.get("mode") == "lockstep":
        noise = dataclasses.replace(noise, seed=int(run.get("seed", 0)))
    return noise


# --- recorded tracks -----------------------------------------------------------------------


def _poses(ticks: list[dict], key: str) -> list[tuple[float, list[float]]]:
    """(t_s, [n, e, d, yaw]) of the ticks whose ``key`` is a whole pose."""
    return [(float(t["t_s"]), [float(v) for v in t[key][:4]]) for t in ticks
            if isinstance(t.get(key), list) and len(t[key]) >= 4 and all(isinstance(v, (int, float)) for v in t[key][:4])]


def _track(rows: list[tuple[float, list[float]]], offset_m=(0.0, 0.0, 0.0)) -> PoseHistory | None:
    """The recorded poses (shifted by ``offset_m``) as the drivers' own pose history (app/drivers/pose_history.py):
    the whole run kept, interpolated between ticks, the nearest end outside them."""
    if len(rows) < 2:
        return None
    track = PoseHistory(keep_s=math.inf, max_extrapolate_s=math.inf)
    for t_s, (n, e, d, yaw) in rows:
        track.add(t_s, PoseNed(n + offset_m[0], e + offset_m[1], d + offset_m[2], yaw))
    return track


class RecordedTruth:
    """``perception.oracle.TruthProvider`` re-rendering the car at the recorded true camera pose."""

    def __init__(self, world, truth: PoseHistory, camera_pose):
        from sitl.render.truth_stream import render_truth  # app may import sitl; only the oracle needs it

        self._render, self.world, self.truth_track, self.camera_pose = render_truth, world, truth, camera_pose

    def truth(self, frame_index: int, stamp_s: float) -> GroundTruth | None:
        labels, uv, visible = self._render(self.world, self.camera_pose(self.truth_track.at(stamp_s)))
        return GroundTruth(labels, uv, visible)


def make_perception(kind: str, run, cfg: dict, sim_cfg: SimConfig, noise: OracleNoise, category,
                    cnn: tuple = (None, None)):
    """The replay's perception; ``cnn`` = (fusion on/off/None, perception YAML or None) for "cnn"."""
    if kind not in PERCEPTIONS:
        raise ValueError(f"--perception: expected one of {', '.join(PERCEPTIONS)}, got {kind!r}")
    if kind == "cnn":
        from app.drivers.perception_worker import PerceptionUnavailable, cnn_perception

        try:
            return cnn_perception(*cnn)
        except PerceptionUnavailable as exc:
            raise ValueError(str(exc)) from None
    rows = _poses(run.ticks, "truth_ned")
    if len(rows) < 2:
        raise RunFolderError(run.path / "ticks.jsonl", "no recorded truth (truth_ned): --perception oracle "
                             "re-renders the truth at the true poses, which only a simulated run records")
    from sitl.physics.world import SimWorld

    car = run.run.get("car")
    if not car:
        raise RunFolderError(run.path / "run.json", "no 'car': the oracle needs the simulated car")
    car_pose = tuple(run.run.get("car_pose") or (0.0, 0.0, 0.0))
    origin_ne = truth_origin_ne(run, cfg)
    if origin_ne != (0.0, 0.0):  # truth relative to the drone's start: place the drone there
        start = tuple(float(v) for v in cfg["start_ned_yaw_rad"][:3])
    else:
        start = (rows[0][1][0], rows[0][1][1], rows[0][1][3])  # the drone's true start (its geoms are not rendered)
    world = SimWorld(sim_cfg, car, start=start, seed=int(run.run.get("seed", 0)), car_pose=car_pose)
    # truth relative to the drone's start: the first true position, as subtracted
    offset = tuple(world.vehicle.truth().position_m) if origin_ne != (0.0, 0.0) else (0.0, 0.0, 0.0)
    truth = _track(rows, offset)
    return OraclePerception(RecordedTruth(world, truth, mount_pose_fn(sim_cfg.camera)), category, noise)


# --- the observations ----------------------------------------------------------------------


def infer_vehicle(tick: dict, previous_state: str | None, table, aborts: dict) -> VehicleStatus:
    """Vehicle status of a tick that did not record it (see the module docstring).

    Offboard is on while the state before or after this tick's step is flown in
    offboard (so OFFBOARD_START's success and DONE's landing replay as recorded),
    and off from a recorded "vehicle left offboard" abort on.
    """
    if isinstance(tick.get("vehicle"), dict):
        return from_dict(VehicleStatus, tick["vehicle"], source="ticks.jsonl", key="vehicle")
    t_s = float(tick["t_s"])
    in_air = bool(-_pose(tick.get("pose_ned")).down_m > IN_AIR_ALTITUDE_M)
    flown = [table[s].offboard for s in (previous_state, tick.get("state")) if s in table]
    left_s = aborts.get("vehicle left offboard")
    offboard = any(flown) and not (left_s is not None and t_s >= left_s)
    abort_s = aborts.get("operator abort")
    return VehicleStatus(armed=in_air, in_air=in_air, offboard_active=offboard,
                         operator_abort=abort_s is not None and t_s >= abort_s)


def _pose(v) -> PoseNed:
    """A logged [n, e, d, yaw]; unknown values (logged as null, e.g. no position fix) are NaN."""
    v = list(v or [])[:4] + [None] * (4 - len(list(v or [])[:4]))
    return PoseNed(*(float("nan") if x is None else float(x) for x in v))


async def _frames(video: Path):
    """Every recorded frame, in order, through RecordedVideoSource."""
    source = RecordedVideoSource(video)
    await source.open()
    try:
        async for frame in source:
            yield frame
    finally:
        await source.close()


def _number(v) -> float:
    return float("nan") if v is None else float(v)


def telemetry_of(tick: dict, vehicle: VehicleStatus) -> VehicleTelemetry:
    """The telemetry a recorded tick's core read: the odometry (``pose_ned``), the vehicle status, and
    what ``telemetry`` logged (the odometry's velocity, the fresh ranges, landed; NaN / inferred where a
    run did not log it: the filter then brakes on nothing and floors on odometry)."""
    t_s, logged = float(tick["t_s"]), tick.get("telemetry") or {}
    velocity = list(logged.get("velocity_ned") or [])[:3]
    velocity += [None] * (3 - len(velocity))
    return VehicleTelemetry(
        stamp_s=t_s, pose=_pose(tick.get("pose_ned")), velocity_ned_m_s=tuple(_number(v) for v in velocity),
        armed=vehicle.armed, in_air=vehicle.in_air, landed=bool(logged.get("landed", not vehicle.in_air)),
        flight_mode=LinkFlightMode.OFFBOARD if vehicle.offboard_active else LinkFlightMode.OTHER,
        battery_pct=vehicle.battery_pct, link_alive=vehicle.link_ok,
        range_down_m=_number(logged.get("range_down_m")), range_stamp_s=t_s,
        range_forward_m=_number(logged.get("range_forward_m")), range_forward_stamp_s=t_s)


async def _replay_ticks(run, core: TickCore, perception, latency_s: float, odometry: PoseHistory, table):
    """Drive the tick core (the mission, the safety filter) on every recorded tick; returns per-tick
    (recorded tick, replayed ``TickResult``) pairs."""
    frames = _frames(run.path / "video.avi")
    pending = await anext(frames, None)
    det, rows, by_index = None, [], bool(run.ticks) and all("frame_index" in t for t in run.ticks)
    aborts: dict[str, float] = {}
    for e in run.events:
        if e.get("kind") == "abort" and isinstance(e.get("reason"), str):
            aborts.setdefault(e["reason"], float(e["t_s"]))
    runner_stamps = {int(t["frame_index"]): float(t["frame_stamp_s"]) for t in run.ticks
                     if isinstance(t.get("frame_index"), int) and isinstance(t.get("frame_stamp_s"), (int, float))}
    previous_state, previous_t = None, None
    for tick in run.ticks:
        t_s = float(tick["t_s"])
        want = tick.get("frame_index") if by_index else None
        while pending is not None and ((by_index and want is not None and pending.index <= want)
                                       or (not by_index and pending.stamp_s + latency_s <= t_s + 1e-9)):
            stamp_s = runner_stamps.get(pending.index, pending.stamp_s)  # on the runner's clock if logged
            det = perception.process(pending.image, stamp_s, pending.index)
            pending = await anext(frames, None)
        use = det if (not by_index or (want is not None and det is not None and det.frame_index == want)) else None
        at_capture = None
        if use is not None:
            at_capture = _pose(tick["pose_at_capture"]) if tick.get("pose_at_capture") else odometry.at(use.stamp_s)
        vehicle = infer_vehicle(tick, previous_state, table, aborts)
        dt_s = tick.get("dt_s")
        if not isinstance(dt_s, (int, float)):
            dt_s = 1.0 / TICK_HZ if previous_t is None else t_s - previous_t
        rows.append((tick, core.step(TickInput(t_s, telemetry_of(tick, vehicle), use, at_capture, float(dt_s),
                                               operator_abort=vehicle.operator_abort))))
        previous_state, previous_t = tick.get("state"), t_s
    await frames.aclose()
    return rows


# --- the replay ----------------------------------------------------------------------------


def _captured(events) -> list[str]:
    return [e.get("part") for e in events if e.get("kind") == "part_captured"]


def replay_run(run_dir: str | Path, perception: str = "oracle", out_dir: str | Path | None = None,
               noise_overrides: dict | None = None, fusion: str | None = None,
               perception_config: str | None = None) -> dict:
    """Replay ``run_dir`` (see the module docstring); writes ``replay.json`` in ``out_dir`` (default: the run).

    ``noise_overrides``: ``OracleNoise`` fields replacing the logged noise (``--oracle-noise``,
    ``--oracle-drop``): the same frames and odometry with other oracle noise, a what-if whose
    divergence from the recording is the point; oracle perception only. ``fusion`` ("on"/"off",
    None: the configuration's) and ``perception_config`` apply to ``perception="cnn"``."""
    if noise_overrides and perception != "oracle":
        raise ValueError(f"--perception {perception}: the oracle's noise ({', '.join(sorted(noise_overrides))}) "
                         "applies only to --perception oracle")
    run = load_run(run_dir)
    if not run.ticks:
        raise RunFolderError(run.path / "ticks.jsonl", "no tick recorded: nothing to replay")
    video = run.path / "video.avi"
    if not video.is_file() or not sidecar_path(video).is_file():
        raise RunFolderError(video, "not found (with its video.frames.jsonl): replay needs the recorded "
                             "frames; record the run with video on")
    source = str(run.path / "config.yaml")
    cfg = _read_config(run.path)
    sim_cfg = sim_config_of(cfg, source)
    plan, mcfg = mission_of(cfg, source)
    noise = noise_of(cfg, run.run, source)
    noise = dataclasses.replace(noise, **noise_overrides) if noise_overrides else noise
    odometry = _track(_poses(run.ticks, "pose_ned"))
    if odometry is None:
        raise RunFolderError(run.path / "ticks.jsonl", "fewer than two ticks with pose_ned")
    percept = make_perception(perception, run, cfg, sim_cfg, noise, plan.category,
                              cnn=(None if fusion is None else fusion == "on", perception_config))
    camera = PinholeCamera.from_config(sim_cfg.camera)
    # the re-estimations taken at the ticks the run took them (a real-time run takes one when it is done)
    takes = [i + 1 for i, t in enumerate(run.ticks) if t.get("job_taken")]
    mission = Mission(plan, mcfg, camera, controllers_from_control(camera, sim_cfg.camera),
                      seed=int(run.run.get("seed", 0)), jobs=RecordedTakes(takes))
    core = TickCore(mission, SafetyFilter(safety_of(cfg, source)))
    latency_s = float(sim_cfg.camera.latency_s) + noise.latency_s
    rows = asyncio.run(_replay_ticks(run, core, percept, latency_s, odometry, build_state_table(mcfg)))
    percept.close()
    replayed_events = [e.as_dict() for _, result in rows for e in result.out.events]
    result = {"run_dir": str(run.path), "perception": perception, "cut_short": run.cut_short,
              "noise_overrides": dict(noise_overrides or {}),
              "frame_source": "ticks.frame_index" if all("frame_index" in t for t in run.ticks) else "stamps",
              "vehicle_source": "ticks.vehicle" if all("vehicle" in t for t in run.ticks) else "inferred",
              "pose_at_capture_source": ("ticks.pose_at_capture" if all("pose_at_capture" in t for t in run.ticks)
                                         else "interpolated"),
              **compare(rows),
              "recorded_captures": _captured(run.events), "replayed_captures": _captured(replayed_events),
              "telemetry_source": "ticks.telemetry" if all("telemetry" in t for t in run.ticks) else "inferred",
              "recorded_final_state": run.ticks[-1].get("state"), "replayed_final_state": rows[-1][1].out.state}
    result["notes"] = replay_notes(run, result)
    out = Path(out_dir) if out_dir is not None else run.path
    out.mkdir(parents=True, exist_ok=True)
    (out / REPLAY_JSON).write_text(json.dumps(result, indent=2) + "\n")
    result["replay_json"] = str(out / REPLAY_JSON)
    return result
