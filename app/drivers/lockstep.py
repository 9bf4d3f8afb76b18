"""The lockstep runner: one simulated flight, deterministic, as fast as the CPU allows.

``run_lockstep(car, seed, sim_cfg) -> summary`` flies the inspection mission on the
built-in simulator (``sitl.physics.world.SimWorld``) with oracle perception on EVERY camera frame
in order (docs/design.md "Data flow": lockstep mode), or with the CNN on the frames its real-time
worker would have taken (app/drivers/lockstep_perception.py). It drives the same pieces as the
real-time runner (app/drivers/runner.py), on simulated time. Per control step (``world.control_dt_s``):

1. the world steps behind a ``SimLink`` (app/links/link_sim.py: the vehicle link of the simulated
   autopilot, re-sending the last setpoint as MAVSDK does); its telemetry joins the pose history
   (app/drivers/pose_history.py);
2. frames whose latency elapsed are perceived and each is paired with the odometry at its
   capture time (docs/design.md "Pitfalls": frames arrive late); the mission gets each result once the
   perception's own latency has passed too, as app/drivers/replay.py assumes;
3. the setpoint stream (app/drivers/setpoints.py) sends the newest command when its 25 Hz period is due;
   a command older than ``watchdog_s`` is replaced by hover and raises a ``watchdog`` event;
4. every ``mission_dt_s`` the tick core runs (app/drivers/tick_core.py: observation, mission step,
   safety filter, the log's lines, captures), its command goes to the stream and its action
   through ``perform_action`` to the link, exactly as in real time;
5. what the real-time runner catches and the mission cannot (a step that raises or stalls, a link
   silent for ``link_end_s``) starts the runner's emergency on simulated time (app/drivers/lockstep_emergency.py).

``faults`` (app/drivers/flight_hooks.py) is where `mavinspect faults` injects one fault; the default is the identity.

Captures are scored against ground truth (app/sim/scoring.py) at the TRUE camera pose of the
frame the mission converged on. Everything is written to a run folder (app/report/runlog.py).
"""

from __future__ import annotations

import collections
import dataclasses
import time
import traceback
import zlib
from pathlib import Path

import numpy as np

from config import SimConfig, load_sim_config, replace_from_dict
from config.category import car_category
from control.geometry import PinholeCamera, yaw_of
from control.safety import SafetyConfig, SafetyFilter
from control.types import PoseNed
from mission.machine import Mission
from mission.plan import load_mission
from mission.wiring import controllers_from_control
from perception.oracle import OracleNoise, OraclePerception
from sitl.cars.car import is_car_path
from sitl.physics.world import SimWorld

from app.evaluation.eval_variants import NOMINAL, Variant
from app.drivers.flight_hooks import NO_FAULTS, FlightHooks
from app.drivers.frame_guard import RepeatedFrames
from app.links.link_sim import SimLink
from app.drivers.lockstep_emergency import LockstepEmergency
from app.drivers.lockstep_perception import CNN_LATENCY_S, EveryFrame, WorkerEmulation, cnn_for_lockstep
from app.drivers.mission_tick import capture_meta, part_entries, percentile_ms, perform_action, planned_parts
from app.drivers.pose_history import PoseHistory
from app.drivers.setpoints import SETPOINT_HZ, WATCHDOG_S, LockstepSetpoints
from app.drivers.tick_core import KEEP_FRAMES, TICK_HZ, TickCore, TickInput
from app.sim.oracle_truth import SimWorldTruth
from app.report.runlog import RunFolder, default_run_dir, to_jsonable
from app.sim.safety_margins import (CNN_SPHERE_CLEARANCE_M, MIN_HEIGHT_ABOVE_HOME_M,  # noqa: F401 (re-exported)
                                    SPHERE_CLEARANCE_M, simulated_safety)
from app.sim.scoring import score_capture
from app.sim.start_pose import draw_start

MISSION_DT_S = 1.0 / TICK_HZ


def default_safety(sim_cfg: SimConfig, perception: str = "oracle", **overrides) -> SafetyConfig:
    """The SafetyConfig for the simulated drone (its radius from ``sim_cfg.drone``); the margin to the
    hull estimate is wider when the CNN's keypoints built it (app/sim/safety_margins.py, shared with
    ``mavinspect fly``'s defaults)."""
    return dataclasses.replace(simulated_safety(sim_cfg.drone.radius_m, perception), **overrides)


def run_now(coro):
    """The result of a coroutine that never suspends: SimLink's commands act on the simulated
    autopilot at once, so the lockstep runner drives ``perform_action`` (the real-time runner's
    action dispatch) without an event loop."""
    try:
        coro.send(None)
    except StopIteration as done:
        return done.value
    coro.close()
    raise RuntimeError("a lockstep link call suspended; SimLink's commands must act at once")


def restrict_sides(plan, sides: tuple[str, ...] | None):
    """The plan with parts only on ``sides`` (None: all); the ring of sides is kept."""
    if sides is None:
        return plan
    unknown = set(sides) - set(plan.side_names)
    if unknown:
        raise ValueError(f"sides: {sorted(unknown)} not in the plan's sides {list(plan.side_names)}")
    return dataclasses.replace(plan, sides=tuple(
        s if s.name in sides else dataclasses.replace(s, parts=()) for s in plan.sides))


@dataclasses.dataclass(frozen=True)
class CnnOptions:
    """A lockstep CNN run's perception: fusion on/off (None: the YAML's), perception YAML, torch threads,
    and the real-time worker's per-frame latency it emulates (app/drivers/lockstep_perception.py)."""
    fusion: bool | None = None
    config_file: str | None = None
    threads: int | None = None
    latency_s: float = CNN_LATENCY_S


def _perceiver(kind: str, noise: OracleNoise, cnn: CnnOptions | None, seed: int, sim_cfg: SimConfig):
    """A maker of the run's perceiver from the world's truth (the CNN is loaded now: a missing weights
    file fails before the run folder exists)."""
    if kind == "cnn":
        worker = WorkerEmulation(cnn_for_lockstep(cnn.fusion, cnn.config_file, cnn.threads), cnn.latency_s)
        return lambda truth: worker
    noise = dataclasses.replace(noise, seed=seed)
    return lambda truth: EveryFrame(OraclePerception(truth, car_category(), noise), sim_cfg.camera.latency_s)


def run_seed(car: str, seed: int) -> int:
    """The simulator's seed for (car, seed): different cars get different noise and starts.

    A car YAML goes by its name, the file's stem, wherever the file is: `mavinspect eval --random-cars N
    --seed S --out DIR` flies the same flights into any DIR (it used to hash the absolute path, so a
    random-car figure depended on where the evaluation wrote its cars)."""
    key = Path(str(car)).stem if is_car_path(car) else str(car)
    return int(seed) * 1_000_003 + zlib.crc32(key.encode()) % 1_000_003


def run_lockstep(car: str, seed: int, sim_cfg: SimConfig | None = None, mission_file=None,
                 perception: str = "oracle", noise: OracleNoise = OracleNoise(),
                 out_dir: str | Path | None = None, max_time_s: float = 400.0,
                 safety_cfg: SafetyConfig | None = None, video: bool = False,
                 sides: tuple[str, ...] | None = None, camera: dict | None = None,
                 mission_dt_s: float = MISSION_DT_S, argv: list[str] | None = None,
                 cnn: CnnOptions | None = None, start: tuple[float, float, float] | None = None,
                 variant: Variant = NOMINAL, on_tick=None, faults: FlightHooks = NO_FAULTS) -> dict:
    """Fly one simulated inspection in lockstep; returns the run's summary (also summary.json).

    ``perception`` "oracle" (``noise``) or "cnn" (``cnn``: fusion, perception YAML, torch threads and
    the worker's modelled latency; app/drivers/lockstep_perception.py). ``start``: the drone's ground start
    (north_m, east_m, yaw_rad); None draws one facing the car from ``seed`` (app/sim/start_pose.py).
    ``variant``: the evaluation's condition and ablation (app/evaluation/eval_variants.py), applied to the
    simulator's and the mission's configuration, the mission's camera, the servo tuning and the CNN.
    ``on_tick(t_s, state, parts_captured)``: called after every mission tick (progress reports).
    ``faults``: where an injected fault enters the flight (app/drivers/flight_hooks.py; `mavinspect faults`)."""
    if perception not in ("oracle", "cnn"):
        raise ValueError(f"--perception: expected oracle or cnn, got {perception!r}")
    cnn = CnnOptions() if cnn is None and perception == "cnn" else cnn
    sim_cfg = load_sim_config() if sim_cfg is None else sim_cfg
    if camera:
        sim_cfg = replace_from_dict(sim_cfg, {"camera": camera}, source="--camera")
    sim_cfg = variant.sim(sim_cfg)
    cnn = variant.cnn(cnn)
    safety_cfg = default_safety(sim_cfg, perception) if safety_cfg is None else safety_cfg
    plan, mcfg = load_mission(mission_file)
    plan = restrict_sides(plan, sides)
    mcfg = variant.mission(mcfg)
    if start is None:
        start = draw_start(car, run_seed(car, seed), sim_cfg.camera, altitude_m=mcfg.takeoff.altitude_m)
    out = Path(out_dir) if out_dir is not None else default_run_dir(car, seed)
    config = {"sim": sim_cfg, "mission": {"file": str(mission_file) if mission_file else None,
                                          "plan": plan, "config": mcfg},
              "perception": {"kind": perception, **({"noise": noise} if perception == "oracle" else {"cnn": cnn})},
              "safety": safety_cfg,
              "runner": {"max_time_s": max_time_s, "mission_dt_s": mission_dt_s, "watchdog_s": WATCHDOG_S,
                         "setpoint_hz": SETPOINT_HZ,
                         "video": video, "sides": sides, "start_ned": start},
              "variant": variant.describe()}
    perceiver = _perceiver(perception, noise, cnn, seed, sim_cfg)
    with RunFolder(out, mode="lockstep", car=car, seed=seed, perception=perception,
                   config=to_jsonable(config), argv=argv) as log:
        flight = _Flight(car, seed, sim_cfg, plan, mcfg, perceiver, safety_cfg, start, log, mission_dt_s, variant,
                         faults)
        flight.on_tick = on_tick
        if video:
            log.open_video(sim_cfg.camera.rate_hz, (sim_cfg.camera.width_px, sim_cfg.camera.height_px))
        try:
            summary = flight.fly(max_time_s, video)
        finally:
            flight.perceiver.close()
        summary["run_dir"] = str(out)
        log.write_summary(summary)
        log.outcome = summary["outcome"]
    return summary


class _Flight:
    """The loop of one lockstep flight: the world behind a ``SimLink``, its perceiver, the tick core
    (app/drivers/tick_core.py) and the setpoint stream (app/drivers/setpoints.py), all on simulated time."""

    def __init__(self, car, seed, sim_cfg, plan, mcfg, perceiver, safety_cfg, start, log: RunFolder, mission_dt_s,
                 variant: Variant = NOMINAL, hooks: FlightHooks = NO_FAULTS):
        self.car = car
        self.world = SimWorld(sim_cfg, car, start=start, seed=run_seed(car, seed), lazy_frames=True)
        self.link = SimLink(self.world)
        run_now(self.link.connect())
        self.truth = SimWorldTruth(self.world)
        self.perceiver = perceiver(self.truth)
        self.camera = variant.mission_camera(PinholeCamera.from_config(sim_cfg.camera))  # what the mission believes
        self.plan, self.mcfg, self.log, self.dt_s = plan, mcfg, log, mission_dt_s
        self.mission = Mission(plan, mcfg, self.camera,
                               controllers_from_control(self.camera, sim_cfg.camera, tuning=variant.tuning()), seed=seed)
        self.core = TickCore(self.mission, SafetyFilter(safety_cfg))
        self.streamer = LockstepSetpoints(lambda now_s, cmd: run_now(self.link.send_velocity_body(cmd)),
                                          on_event=self.log.event)
        self.history = PoseHistory()
        self.frames: collections.OrderedDict[int, tuple] = collections.OrderedDict()  # index -> (frame, det)
        self.pending: collections.deque[tuple] = collections.deque()  # (available_s, det, det_pose), in order
        self.started_wall_s = time.perf_counter()
        self.on_tick = None
        # what the real-time runner does when the mission cannot (a raising or stalled step, a dead link)
        self.emergency = LockstepEmergency(lambda: self.link, self.streamer, log, mcfg.takeoff.altitude_m, run_now,
                                           low_battery_pct=mcfg.abort.low_battery_pct)
        self.busy_since_s: float | None = None  # a mission step that has not returned (a hook's hang)
        self.stopped_by_hooks = False
        self.repeated = RepeatedFrames(log.event)
        self.hooks = hooks
        hooks.attach(self)

    def fly(self, max_time_s: float, video: bool = False) -> dict:
        world, det, det_pose, next_s, last_tick_s = self.world, None, None, 0.0, None
        while world.time_s < max_time_s:
            self.link.step()
            now, tel = world.time_s, self.link.telemetry()
            self.history.add(now, tel.pose)
            for f in self.hooks.frames(now, self.truth.poll_frames()):
                if not self.repeated.repeat(_picture_key(f), now):  # a frozen stream's repeats are not perceived
                    self.perceiver.offer(f)
                if video:
                    self.log.video.write(_video_frame(f))
            for available_s, perceived, f in self.hooks.perceived(now, self.perceiver.ready(now)):
                self.pending.append((available_s, perceived, self.history.at(f.stamp_s)))
                self.frames[f.index] = (f, perceived)
                while len(self.frames) > KEEP_FRAMES:
                    self.frames.popitem(last=False)
            while self.pending and self.pending[0][0] <= now + 1e-9:
                _, det, det_pose = self.pending.popleft()
            for e in world.pop_events():
                self.log.event({"t_s": e.time_s, "kind": e.kind, "source": "sim", **to_jsonable(e.detail)})
            self.streamer.step(now)
            self.emergency.step(now)
            if self.emergency.finished:
                break
            if self.hooks.done(now):
                self.stopped_by_hooks = True
                break
            if now + 1e-9 < next_s:
                continue
            next_s += self.dt_s
            last = self.core.last
            self.emergency.watch(now, tel, None if last is None else last.out.state,
                                 None if self.busy_since_s is None else now - self.busy_since_s)
            if self.emergency.active:
                continue
            result = self._tick(now, self.dt_s if last_tick_s is None else now - last_tick_s, tel, det, det_pose)
            if result is None:  # the step has not returned (a hang): no new command, the watchdog ages it
                continue
            last_tick_s = now
            if self.on_tick is not None:
                self.on_tick(now, self.mission.state, len(self.mission.progress.captured))
            if result.out.finished:
                break
        m = self.mission
        for part in planned_parts(self.plan):  # parts the run never got to: its last view
            if part.name not in m.progress.captured and part.name not in m.progress.skipped:
                self._last_view(part.name, world.time_s, "not reached")
        return self._summary(world.time_s >= max_time_s)

    def _tick(self, now, dt_s, tel, det, det_pose):
        truth = self.world.vehicle.truth()
        tick = TickInput(now, tel, det, det_pose if det is not None else None, dt_s,
                         truth_ned=PoseNed(*truth.position_m, yaw_of(truth.R_world_body)),
                         clearance_m=self.world.clearance_m())
        try:
            result = self.hooks.tick(now, self.core.step, tick)
        except Exception as exc:  # as the real-time runner: an event, then its emergency (hover, hold, land)
            error = f"{type(exc).__name__}: {exc}"
            self.log.event({"t_s": now, "kind": "mission_error", "source": "runner", "error": error,
                            "traceback": traceback.format_exc(limit=-4)})
            self.busy_since_s = None
            self.emergency.start(now, f"mission error: {error}")
            return None
        if result is None:
            self.busy_since_s = now if self.busy_since_s is None else self.busy_since_s
            return None
        self.busy_since_s = None
        for e in result.events:
            self.log.event(e)
            if e.get("kind") == "part_skipped":
                self._last_view(e["part"], now, e.get("reason"))
        for request in result.captures:
            self._capture(request)
        self.log.tick(result.tick)
        self.streamer.set(result.command, now)
        for e in run_now(perform_action(self.link, result.action, now, self.mcfg.takeoff.altitude_m)):
            self.log.event({**e, "source": "runner"})
        return result

    def _capture(self, request) -> None:
        """Save the frame the mission converged on; score it at that frame's TRUE camera pose."""
        f, det = self.frames.get(request.frame_index, (None, None))
        target = next(p.area_target_pct for p in planned_parts(self.plan) if p.name == request.part)
        if f is None:
            self.log.event({"t_s": request.t_s, "kind": "capture_failed", "source": "runner", "part": request.part,
                            "frame_index": request.frame_index, "error": "the frame is no longer kept"})
            return
        score = score_capture(self.world, f.T_world_cam, request.part, target)
        mask = det.mask_of(self.plan.category.instance_id(request.part))
        meta = capture_meta(request.t_s, f.index, f.stamp_s, self.history.at(f.stamp_s), request.area_pct,
                            request.centroid_offset, target, score.as_dict())
        self.log.capture(request.part, f.rgb, mask, meta)

    def _last_view(self, part: str, now: float, why) -> None:
        """Save the newest kept frame and its mask of ``part``: what the run saw when it gave the part up."""
        if not self.frames:
            return
        f, det = next(reversed(self.frames.values()))
        mask = det.mask_of(self.plan.category.instance_id(part)) if det is not None else None
        self.log.last_view(part, f.rgb, mask, {"t_s": now, "frame_index": f.index, "frame_stamp_s": f.stamp_s,
                                               "state": self.mission.state, "reason": why})

    def _summary(self, ran_out: bool) -> dict:
        m = self.mission
        if self.emergency.active:
            outcome = f"aborted: {self.emergency.reason}"
        elif self.stopped_by_hooks:
            outcome = f"stopped in {m.state}: the fault case was decided" + (
                f" (mission aborted: {m.abort_reason})" if m.abort_reason else "")
        elif ran_out:
            outcome = f"aborted: max_time_s {self.world.time_s:.0f} s reached in {m.state}"
        elif m.abort_reason is not None:
            outcome = f"aborted: {m.abort_reason}"
        else:
            outcome = "completed"
        return {"outcome": outcome, "car": self.car, "duration_s": self.world.time_s,
                "mission_time_s": self.world.time_s, "wall_time_s": time.perf_counter() - self.started_wall_s,
                "collisions": self.world.collision_count, "min_clearance_m": self.core.min_clearance_m,
                "parts": part_entries(self.plan, self.log.captures, scored=True),
                "frames_processed": self.perceiver.frames_processed,
                "frames_dropped": self.perceiver.frames_dropped,
                "setpoint_gap_p99_ms": percentile_ms(self.streamer.gaps_s, 99.0),
                "time_per_state_s": dict(self.core.time_per_state_s), "final_state": m.state,
                "captured": list(m.progress.captured), "skipped": list(m.progress.skipped)}


def _picture_key(f) -> np.ndarray:
    """What decides a simulated frame's picture: its camera pose (sitl.physics.world.CameraFrame: the image is a
    function of the pose alone), so a repeat is found without rendering either frame; a frozen stream's
    frames (app/faults/fault_cases.py VideoFreeze) repeat the frozen frame's pose."""
    T = f.T_world_cam
    return np.concatenate([np.asarray(T.R, float).ravel(), np.asarray(T.t, float).ravel()])


def _video_frame(f):
    from app.video.video import Frame

    return Frame(f.rgb, f.stamp_s, f.index)
