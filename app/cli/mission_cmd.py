"""``mavinspect sim`` (the README's main job) and ``mavinspect fly``: the inspection mission in real time.

``mavinspect sim [--car NAME|FILE] [--seed S] [--perception oracle|cnn] [--out DIR]`` starts
``mavinspect sim serve`` as a child process (free ports, ``--truth`` for the oracle, the start
pose of ``app.sim.start_pose.draw_start(seed)``, its truth events into the run folder), then flies
exactly what a real drone would be flown with: ``MavsdkLink`` over UDP MAVLink, the MJPEG
stream with its capture stamps, perception in a worker process (the oracle reads the
simulator's truth stream), ``app.drivers.runner.run_realtime``; the run is scored by the simulator's ground
truth (app/sim/sim_truth.py). The child is stopped with SIGINT (then SIGTERM) at the end, whatever happened.

``mavinspect fly --connect URL --video URL [--config FILE]`` is the same path on a real drone
or PX4 SITL: only the link URL, the video source and the perception differ (no oracle there).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from config import CameraConfig, ConfigError, SimConfig, load_sim_config
from control.geometry import PinholeCamera
from control.safety import SafetyFilter

from app.cli.fly_config import DEFAULTS_SOURCE, FlyConfig, check_flyable, load_fly_config, mission_config_for
from app.drivers.perception_worker import PerceptionUnavailable, check_cnn_weights, cnn_perception, stream_oracle
from app.drivers.runner import run_realtime
from app.drivers.runner_config import RunnerConfig
from app.sim.sim_truth import MONITOR_RATE_HZ, FollowTruth, SimTruth
from app.drivers.status import summary_text

READY_LINE = "Ctrl-C to stop"
SERVE_START_TIMEOUT_S = 30.0
CONNECT_TIMEOUT_S = 20.0
# The simulator child's CPU priority below the runner's (os.nice): on a real drone the world costs the
# companion computer nothing, so on a machine short of CPU the runner's setpoint stream must not lose
# to the simulator; the perception worker sits lower still (app/drivers/perception_worker.py WORKER_NICE).
SIM_CHILD_NICE = 5


class MissionCommandError(ValueError):
    """A mission command cannot run; the message says why (the CLI prints it, exit code 2)."""


# --- perception choice (the same for sim and fly) ------------------------------------------


def fusion_choice(args) -> bool | None:
    """``--fusion on|off`` as a bool; None (not given) keeps config/perception.yaml's choice."""
    value = getattr(args, "fusion", None)
    return None if value is None else value == "on"


def perception_factory(name: str, truth_url: str | None, fusion: bool | None = None, noise=None,
                       cnn_config: str | None = None):
    """The picklable factory of the worker's perception; a clear error when it is not available."""
    if name == "oracle":
        if truth_url is None:
            raise MissionCommandError("--perception oracle needs the simulator's ground truth: it exists only "
                                      "under `mavinspect sim`, or `mavinspect fly --truth URL` through `sim follow "
                                      "--truth` (use --perception cnn on a real drone)")
        return functools.partial(stream_oracle, truth_url, noise)  # noise: OracleNoise or None
    if name == "cnn":
        try:
            check_cnn_weights(cnn_config)  # the networks themselves load in the worker process
        except PerceptionUnavailable as exc:
            raise MissionCommandError(str(exc)) from None
        return functools.partial(cnn_perception, fusion, cnn_config)
    raise MissionCommandError(f"--perception: expected oracle or cnn, got {name!r}")


# --- ports and the simulator child ---------------------------------------------------------


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class SimPorts:
    mavlink: int
    gcs: int
    video: int
    truth: int

    @staticmethod
    def free() -> "SimPorts":
        return SimPorts(free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), free_port(), free_port())


def child_sim_config(sim_cfg: SimConfig, ports: SimPorts) -> SimConfig:
    """The child's config: our free ports, and OS-chosen local ports (never a fixed one that a
    concurrent run holds)."""
    mav = dataclasses.replace(sim_cfg.mavlink, offboard_port=ports.mavlink, gcs_port=ports.gcs,
                              offboard_local_port=0, gcs_local_port=0)
    return dataclasses.replace(sim_cfg, mavlink=mav, video=dataclasses.replace(sim_cfg.video, port=ports.video))


class ChildProcess:
    """``cmd`` (a simulator command: it prints ``READY_LINE`` once up) as a child process in its own session,
    its output in ``log_path``; ``stop()`` ends it whatever state it is in."""

    def __init__(self, cmd: list[str], log_path: Path):
        self.cmd, self.log_path = cmd, log_path
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = SERVE_START_TIMEOUT_S) -> None:
        self._log = open(self.log_path, "w")
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env, cwd=root,
                                     start_new_session=True)  # our SIGINT is for us; we stop it ourselves
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise MissionCommandError(f"the simulator exited with code {self.proc.returncode} while starting:\n"
                                          + self.tail())
            if READY_LINE in self.log_path.read_text(errors="replace"):
                return
            time.sleep(0.1)
        self.stop()
        raise MissionCommandError(f"the simulator did not start within {timeout_s:g} s:\n" + self.tail())

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT (the child's clean stop), then SIGTERM, then SIGKILL."""
        p = self.proc
        if p is None:
            return None
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if p.poll() is not None:
                break
            p.send_signal(sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(wait_s)
        self._log.close()
        return p.returncode


class SimChild(ChildProcess):
    """``python -m app.cli sim serve ...`` as a child process, its output in ``log_path``."""

    def __init__(self, car: str, start, seed: int, config_file: Path, ports: SimPorts, events_path: Path,
                 log_path: Path, truth: bool, state_path: Path | None = None, faults_path: Path | None = None):
        north, east, yaw_rad = start
        cmd = [sys.executable, "-m", "app.cli", "sim", "serve", "--car", car,
               f"--start={north:.4f},{east:.4f},{math.degrees(yaw_rad):.3f}", "--seed", str(seed),
               "--config", str(config_file), "--events", str(events_path), "--nice", str(SIM_CHILD_NICE)]
        cmd += ["--truth", str(ports.truth)] if truth else []
        cmd += ["--state-log", str(state_path)] if state_path is not None else []
        cmd += ["--faults", str(faults_path)] if faults_path is not None else []
        super().__init__(cmd, log_path)


# --- the commands ----------------------------------------------------------------------------


def _mission(camera_cfg: CameraConfig, seed: int, mission_file=None):
    from mission.plan import load_mission

    return _build_mission(*load_mission(mission_file), camera_cfg, seed)


def _build_mission(plan, cfg, camera_cfg: CameraConfig, seed: int):
    from mission.jobs import ThreadJobs
    from mission.machine import Mission
    from mission.wiring import controllers_from_control

    camera = PinholeCamera.from_config(camera_cfg)
    # real time: a re-estimation not done at its due tick is taken when it is, never waited for (mission/jobs.py)
    return Mission(plan, cfg, camera, controllers_from_control(camera, camera_cfg), seed=seed,
                   jobs=ThreadJobs(wait_late=False)), camera


def _config_record(args, **parts) -> dict:
    from app.report.runlog import to_jsonable

    cli = {k: v for k, v in vars(args).items() if k != "func" and not callable(v)}
    return {"cli": to_jsonable(cli), **{k: to_jsonable(v) for k, v in parts.items()}}


class FlightInterrupts:
    """SIGINT and SIGTERM over a flight command. Before the flight they stop the command (a
    KeyboardInterrupt: nothing was armed); during it the runner has them (abort and land; a second
    SIGINT lands at once: app/drivers/runner_parts.py ``SignalAborts``); after it they are noted and ignored
    until the run's record (summary.json, run.json, the report) is written, so that a Ctrl-C pressed
    once too often never loses the flight's record."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.flying = False
        self.ignored: list[str] = []
        self._previous: dict = {}

    def __enter__(self) -> "FlightInterrupts":
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        if not self.flying:
            raise KeyboardInterrupt
        if not self.ignored:
            print("mavinspect: the flight is over; writing its record first (interrupt ignored)", file=sys.stderr)
        self.ignored.append(signal.Signals(signum).name)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


async def _fly(link, video, factory, mission, camera, safety, run, runner_cfg, truth=None,
               interrupts: FlightInterrupts | None = None) -> dict:
    """Connect, fly, close: the one path of both commands."""
    try:
        await link.connect(timeout_s=CONNECT_TIMEOUT_S)
        async with video:
            if interrupts is not None:
                interrupts.flying = True  # from here on a signal never ends the process before its record
            return await run_realtime(link, video, factory, mission, camera, safety, run, runner_cfg, truth)
    finally:
        await link.close()


def _finish(run, summary: dict) -> int:
    from app.report.report import write_report

    run.finish(summary["outcome"])
    try:
        write_report(run.path)
    except Exception as exc:  # the flight's record is complete without its report
        print(f"mavinspect: report.html not written: {exc}", file=sys.stderr)
    print(summary_text(summary, run.path), file=sys.stderr)
    return 0 if summary["outcome"] == "completed" else 1


def cmd_sim(args) -> int:
    """``mavinspect sim``: the whole inspection on the built-in simulator, in real time."""
    from config.category import car_category
    from sitl.cars.car import build_car, load_car

    from app.links.link_mavsdk import MavsdkLink
    from app.drivers.lockstep import default_safety
    from app.sim.oracle_truth import StreamTruth
    from app.report.runlog import RunFolder, default_run_dir
    from app.sim.start_pose import draw_start
    from app.video.video_mjpeg import MjpegVideoSource

    sim_cfg = load_sim_config(getattr(args, "config", None))
    ports = SimPorts.free()
    # The truth stream always runs: the oracle sees through it, and every run is scored by it (collisions,
    # clearance, which parts truly converged), whatever perception flies.
    truth_url = f"http://127.0.0.1:{ports.truth}/truth"
    noise = getattr(args, "oracle_noise", None)  # app/cli/cli.py: --oracle-noise/-drop/-latency (None: none given)
    factory = perception_factory(args.perception, truth_url, fusion_choice(args), noise,
                                 getattr(args, "perception_config", None))  # fails fast, before the simulator starts
    car_model = build_car(load_car(args.car))
    mission, camera = _mission(sim_cfg.camera, args.seed, getattr(args, "mission", None))
    if getattr(args, "start", None):
        from app.cli.cli_values import parse_floats

        north, east, yaw_deg = parse_floats(args.start, 3, "--start")
        start = (north, east, math.radians(yaw_deg))
    else:
        start = draw_start(car_model, args.seed, sim_cfg.camera, altitude_m=mission.cfg.takeoff.altitude_m)
    child_cfg = child_sim_config(sim_cfg, ports)
    safety_cfg = default_safety(sim_cfg, args.perception)  # the simulated drone's sphere, as the lockstep runner
    runner_cfg = RunnerConfig(video_fps=sim_cfg.camera.rate_hz, video_latency_s=sim_cfg.camera.latency_s,
                              perception_delay_s=0.0 if noise is None else noise.latency_s)
    car_name = Path(args.car).stem if args.car.endswith((".yaml", ".yml")) else args.car
    out = Path(args.out) if args.out else default_run_dir(car_name, args.seed)
    run = RunFolder(out, mode="realtime", car=car_name, seed=args.seed, perception=args.perception,
                    config=_config_record(args, sim=child_cfg, start_ned_yaw_rad=start, ports=ports,
                                          mission_plan=mission.plan, mission=mission.cfg, safety=safety_cfg,
                                          runner=runner_cfg, perception={"name": args.perception, "noise": noise}))
    (run.path / "sim_config.yaml").write_text(yaml.safe_dump(_config_record(args, sim=child_cfg)["sim"]))
    child = SimChild(args.car, start, args.seed, run.path / "sim_config.yaml", ports, run.path / "sim_events.jsonl",
                     run.path / "sim_serve.log", truth=True, state_path=run.path / "sim_state.jsonl",
                     faults_path=Path(args.sim_faults) if getattr(args, "sim_faults", None) else None)
    print(f"mavinspect sim: car {car_name!r}, seed {args.seed}, start N {start[0]:.2f} E {start[1]:.2f} "
          f"yaw {math.degrees(start[2]):.1f} deg; run folder {run.path}", file=sys.stderr)
    truth = None
    try:
        child.start()
        run.event({"t_s": run.last_t_s, "kind": "simulator_started", "pid": child.proc.pid})
        truth = SimTruth(StreamTruth(truth_url, rate_hz=MONITOR_RATE_HZ), car_model, sim_cfg.camera,
                         sim_cfg.drone.radius_m, camera, car_category(), run.path / "sim_events.jsonl")
        link = MavsdkLink(f"udpin://127.0.0.1:{ports.mavlink}")
        video = MjpegVideoSource(f"http://127.0.0.1:{ports.video}/video", realtime=True)
        with FlightInterrupts() as interrupts:
            try:
                summary = asyncio.run(_fly(link, video, factory, mission, camera, SafetyFilter(safety_cfg), run,
                                           runner_cfg, truth, interrupts))
            finally:
                if truth is not None:
                    truth.stream.close()
                    truth = None
                code = child.stop()
                if code not in (0, None):
                    print(f"mavinspect: the simulator exited with code {code}; see {child.log_path}",
                          file=sys.stderr)
            return _finish(run, summary)
    except BaseException as exc:
        run.__exit__(type(exc), exc, exc.__traceback__)
        raise
    finally:
        if truth is not None:
            truth.stream.close()
        child.stop()


def cmd_fly(args) -> int:
    """``mavinspect fly``: the inspection on a real drone or PX4 SITL (MAVLink + a video URL)."""
    from app.links.link_mavsdk import MavsdkLink
    from app.report.runlog import RunFolder, default_run_dir
    from app.video.video import OpenCvVideoSource
    from app.video.video_mjpeg import MjpegVideoSource
    from mission.plan import load_mission

    cfg = load_fly_config(args.config)
    plan, mission_cfg = load_mission(cfg.mission_file)
    # refused here, before any link, camera or worker starts: placeholders, calibration, margins (app/cli/fly_config.py)
    check_flyable(cfg, DEFAULTS_SOURCE if args.config is None else str(args.config), plan, mission_cfg)
    truth_url = getattr(args, "truth", None)  # `sim follow --truth`'s stream: a dry run through a SITL
    factory = perception_factory(args.perception, truth_url, fusion_choice(args), None,
                                 getattr(args, "perception_config", None))  # no oracle outside a simulator
    mission, camera = _build_mission(plan, mission_config_for(cfg, mission_cfg), cfg.camera, args.seed)
    out = Path(args.out) if args.out else default_run_dir("drone", args.seed)
    run = RunFolder(out, mode="realtime", car="unknown", seed=args.seed, perception=args.perception,
                    config=_config_record(args, fly=cfg, mission_plan=mission.plan, mission=mission.cfg))
    video = (MjpegVideoSource(args.video) if args.video.startswith("http://") and args.mjpeg
             else OpenCvVideoSource(args.video, realtime=True, latency_s=cfg.camera.latency_s))  # arrival - latency
    truth = None
    try:
        if truth_url is not None:
            from config.category import car_category

            from app.sim.oracle_truth import StreamTruth

            truth = FollowTruth(StreamTruth(truth_url, rate_hz=MONITOR_RATE_HZ), cfg.camera, camera, car_category(),
                                getattr(args, "truth_events", None))
        with FlightInterrupts() as interrupts:
            summary = asyncio.run(_fly(MavsdkLink(args.connect), video, factory, mission, camera,
                                       SafetyFilter(cfg.safety), run, cfg.runner, truth, interrupts=interrupts))
            if truth is not None and not truth.counts_collisions:
                summary["collisions"] = None  # follow counted them (its log); this run did not see them
                run.write_summary(summary)
            return _finish(run, summary)
    except BaseException as exc:
        run.__exit__(type(exc), exc, exc.__traceback__)
        raise
    finally:
        if truth is not None:
            truth.stream.close()


__all__ = ["cmd_sim", "cmd_fly", "perception_factory", "MissionCommandError", "ConfigError", "FlyConfig",
           "load_fly_config"]
