"""The real-time runner's test flight (tests/e2e/test_runner.py): SimWorld and the real MAVLink face in a
thread (as tests/integration/test_links.py), flown through MavsdkLink by the RealtimeRunner.

With the faults the safety paths need: a port that refuses OFFBOARD and records every setpoint
(:class:`FaultyPort`), a face whose telemetry can be silenced (:class:`MuteFace`), a grey video
(:class:`BlankVideo`) and a perception that never detects anything (:func:`blind_oracle`).
:class:`Flight` records the truth at every step (position, mode, clearance, landed).
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import os
import socket
import time

import numpy as np

from app.links.link_mavsdk import MavsdkLink
from app.report.runlog import RunFolder, read_jsonl
from app.drivers.runner import RealtimeRunner
from app.drivers.runner_config import RunnerConfig
from app.drivers.status import StatusLine
from app.video.video import Frame
from config import load_sim_config, replace_from_dict
from config.schema import MavlinkConfig
from control.geometry import PinholeCamera
from control.safety import SafetyConfig, SafetyFilter
from mission.machine import Mission
from mission.plan import load_mission
from mission.wiring import controllers_from_control
from sitl.mavlink.mavlink_face import MavlinkFace
from sitl.types import CommandReply, CommandResult, FlightMode, LandedState
from sitl.physics.world import SimWorld

from fake_autopilot import RealtimeLoop

START = (-6.0, 0.0, 0.0)  # 6 m south of the car, facing it (north)
ALT_M = 1.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FaultyPort:
    """``world.port`` with faults: refuse OFFBOARD; record setpoints (wall time, velocity)."""

    def __init__(self, port, refuse_offboard: bool = False):
        self._port, self.refuse_offboard = port, refuse_offboard
        self.setpoints: list[tuple[float, tuple]] = []
        self.commands: list[str] = []  # modes asked for, and "land"

    def land(self, now_s):
        self.commands.append("land")
        return self._port.land(now_s)

    def __getattr__(self, name):
        return getattr(self._port, name)

    def set_mode(self, now_s, mode):
        self.commands.append(mode.name)
        if mode == FlightMode.OFFBOARD and self.refuse_offboard:
            return CommandReply(CommandResult.DENIED, "Offboard denied: test refuses it")
        return self._port.set_mode(now_s, mode)

    def offboard_setpoint(self, now_s, setpoint):
        self.setpoints.append((time.monotonic(), tuple(setpoint.velocity_m_s or ())))
        self._port.offboard_setpoint(now_s, setpoint)


class MuteFace:
    """The face, but its telemetry can be silenced (a radio link that stops)."""

    def __init__(self, face):
        self._face, self.mute = face, False

    def __getattr__(self, name):
        return getattr(self._face, name)

    def send_due(self, now_s=None):
        return 0 if self.mute else self._face.send_due(now_s)


class BlankVideo:
    """Grey frames at ``rate_hz`` stamped on time.monotonic (what an OpenCV stream source does), each
    with its own sensor noise in one pixel: a stream repeating a frame exactly is a frozen one, which the
    runner does not perceive (app/drivers/frame_guard.py)."""

    frames_dropped = 0

    def __init__(self, rate_hz: float = 10.0, size=(64, 48)):
        self.period_s, self.size, self.index = 1.0 / rate_hz, size, 0

    def __aiter__(self):
        return self

    async def __anext__(self) -> Frame:
        await asyncio.sleep(self.period_s)
        self.index += 1
        image = np.full((self.size[1], self.size[0], 3), 90, np.uint8)
        image[0, 0, 0] = self.index % 256
        return Frame(image, time.monotonic(), self.index)


class NoTruth:
    def truth(self, frame_index, stamp_s):
        return None


class SilentVideo(BlankVideo):
    """A stream that opened but never delivers a frame (a camera still booting, a server with nothing yet)."""

    url = "http://127.0.0.1:9/video"

    async def __anext__(self) -> Frame:
        await asyncio.Event().wait()


class MutePerception:
    """A perception that never answers (picklable into the worker)."""

    def process(self, image, stamp_s, index):
        time.sleep(3600.0)

    def close(self):
        pass


class DyingPerception(MutePerception):
    """A perception whose process dies (as if killed) on its fifth frame, or, given ``flag`` (a path), on
    its first frame after that file appears (the test creates it when the flight reaches a state)."""

    def __init__(self, flag: str | None = None):
        self.n, self.flag = 0, flag

    def process(self, image, stamp_s, index):
        self.n += 1
        if (self.n >= 5) if self.flag is None else os.path.exists(self.flag):
            os._exit(9)
        return blind_oracle().process(image, stamp_s, index)


def blind_oracle():
    """A perception that never detects anything (picklable into the worker)."""
    from config.category import car_category
    from perception.oracle import OraclePerception

    return OraclePerception(NoTruth(), car_category())


class Flight:
    def __init__(self, tmp_path, sim_overrides=None, refuse_offboard=False):
        sim = replace_from_dict(load_sim_config(), sim_overrides or {})
        self.sim = sim
        self.world = SimWorld(sim, "sedan", start=START, seed=0, render=False)
        self.port = FaultyPort(self.world.port, refuse_offboard)
        self.mav_port = free_udp_port()
        cfg = MavlinkConfig(offboard_port=self.mav_port, gcs_port=free_udp_port(), offboard_local_port=0,
                            gcs_local_port=0)
        self.face = MuteFace(MavlinkFace(self.port, cfg))
        self.samples: list[tuple] = []  # (wall_s, true position, mode, clearance_m, landed)
        self.tmp_path = tmp_path

    def step(self, wall_s: float) -> float:
        w = self.world
        w.advance_to(wall_s)
        t = w.vehicle.truth()
        tel = w.port.telemetry()
        self.samples.append((time.monotonic(), t.position_m.copy(), tel.mode, w.clearance_m(),
                             tel.landed_state == LandedState.ON_GROUND))
        return w.time_s

    def fly(self, mission, factory=None, safety=None, runner_cfg=RunnerConfig(hover_s=0.5), during=None,
            timeout_s=45.0, video=None, link_wrap=None):
        run = RunFolder(self.tmp_path / "run", mode="realtime", car="sedan", seed=0, perception="test")
        safety = SafetyFilter(safety or SafetyConfig(drone_radius_m=0.3, min_clearance_m=0.3, min_height_m=0.3))
        camera = PinholeCamera.from_config(self.sim.camera)

        async def main():
            link = MavsdkLink(f"udpin://127.0.0.1:{self.mav_port}")
            await link.connect(timeout_s=10.0)
            flown = link if link_wrap is None else link_wrap(link)
            size = (camera.width_px, camera.height_px)  # frames of another size are not perceived
            runner = RealtimeRunner(flown, BlankVideo(size=size) if video is None else video, factory, mission,
                                    camera, safety, run, runner_cfg,
                                    status=StatusLine(io.StringIO()))
            side = asyncio.ensure_future(during(runner, self)) if during else None
            try:
                summary = await asyncio.wait_for(runner.run_mission(), timeout_s)
            finally:
                if side is not None:
                    side.cancel()
                await link.close()
            return summary, runner

        with self.face._face, RealtimeLoop(self.face, self.step):
            summary, runner = asyncio.run(main())
        run.write_summary(summary)
        run.finish(summary["outcome"])
        self.events = read_jsonl(run.path / "events.jsonl")
        self.ticks = read_jsonl(run.path / "ticks.jsonl")
        self.final_mode = self.world.port.telemetry().mode
        return summary, runner

    def kinds(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]

    def positions_in(self, mode: FlightMode) -> np.ndarray:
        return np.array([p for _, p, m, _, _ in self.samples if m == mode])


def real_mission(sim, **cfg_changes):
    plan, cfg = load_mission()
    cfg = dataclasses.replace(cfg, takeoff=dataclasses.replace(cfg.takeoff, altitude_m=ALT_M),
                              abort=dataclasses.replace(cfg.abort, hold_s=0.5), **cfg_changes)
    camera = PinholeCamera.from_config(sim.camera)
    return Mission(plan, cfg, camera, controllers_from_control(camera, sim.camera), seed=0)


async def wait_state(runner, state: str, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while (runner.last_out is None or runner.last_out.state != state) and time.monotonic() < end:
        await asyncio.sleep(0.05)


def assert_landed_safely(flight: Flight):
    assert flight.samples[-1][4] or flight.final_mode == FlightMode.LAND, flight.final_mode
    assert flight.world.collision_count == 0
    assert min(s[3] for s in flight.samples) > 0.0
