"""The real-time runner and its safety paths, on the real MAVLink face + SimWorld in a thread
(as tests/integration/test_links.py), flown through MavsdkLink; each path ends in a safe state.

Scenarios: perception lost (every frame detects nothing: the mission hovers in place, gives up,
lands), link lost (telemetry stops: the runner lands and ends), stale controller (the mission
hangs: the watchdog sends zero within 0.3 s, then the runner lands), offboard rejected (abort,
land), operator abort (SIGINT: hover, stop offboard, land), battery low (the mission lands),
geofence and clearance (safety reasons logged, the limits hold). Plus unit tests of the pieces.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import io
import math
import os
import signal
import socket
import threading
import time

import numpy as np
import pytest

from app.link_mavsdk import MavsdkLink
from app.mission_tick import HullLog, ReasonLog, part_entries
from app.runlog import RunFolder, read_jsonl
from app.runner import RealtimeRunner, RunnerConfig
from app.pose_history import PoseHistory
from app.runner_parts import ClockMap, DelayLine, MissionThread, TelemetryWatch
from app.setpoints import SetpointStreamer
from app.status import StatusLine
from app.telemetry import LinkFlightMode, VehicleTelemetry
from app.video import Frame
from config import load_sim_config, replace_from_dict
from config.schema import MavlinkConfig
from control.geometry import PinholeCamera
from control.safety import Limit, SafetyConfig, SafetyFilter, SafetyReason
from control.types import PoseNed, VelocityBodyFrd
from mission.machine import Mission
from mission.observation import Action, MissionEvent, MissionOutput
from mission.plan import load_mission
from mission.wiring import controllers_from_control
from sitl.mavlink_face import MavlinkFace
from sitl.types import CommandReply, CommandResult, FlightMode, LandedState
from sitl.world import SimWorld

from fake_autopilot import RealtimeLoop

START = (-6.0, 0.0, 0.0)  # 6 m south of the car, facing it (north)
ALT_M = 1.0


# --- unit tests of the pieces --------------------------------------------------------------


def test_pose_history_interpolates_at_the_capture_time_and_refuses_far_outside():
    h = PoseHistory(keep_s=1.0, max_extrapolate_s=0.1)
    h.add(0.0, PoseNed(0, 0, -1, math.pi - 0.1))
    h.add(0.2, PoseNed(2, 0, -1, -math.pi + 0.1))  # across the +-pi seam
    p = h.at(0.1)
    assert p.north_m == pytest.approx(1.0) and abs(abs(p.yaw_rad) - math.pi) < 1e-9
    assert h.at(0.25).north_m == 2 and h.at(0.5) is None and h.at(-0.5) is None
    h.add(2.0, PoseNed(5, 0, -1, 0))
    assert len(h) == 1  # older than keep_s are gone


def test_clock_map_takes_the_fastest_frame_as_the_offset_and_follows_a_drifting_source():
    m = ClockMap(window_s=1.0)
    for stamp, latency in [(1.0, 0.08), (1.1, 0.05), (1.2, 0.12)]:
        m.observe(stamp, 100.0 + stamp + latency)  # source clock 100 s behind, latencies vary
    assert m.offset_s == pytest.approx(100.05) and m.local(2.0) == pytest.approx(102.05)
    rng = np.random.default_rng(0)
    for k in range(60):  # then the source runs at half speed (an overloaded simulator)
        wall = 101.5 + 0.05 * k
        stamp = 1.45 + 0.5 * (wall - 101.5)
        m.observe(stamp, wall + 0.02 + rng.uniform(0.0, 0.03))  # 20-50 ms in transport
    true_offset = wall - stamp
    assert m.drift == pytest.approx(0.5, abs=0.05)
    assert abs(m.offset_s - (true_offset + 0.02)) < 0.015  # within the transport jitter, not the drift
    known = ClockMap(min_latency_s=0.04)  # a camera that sends each frame 40 ms after its capture
    known.observe(5.0, 5.0 + 0.04 + 0.003)
    assert known.local(5.0) == pytest.approx(5.003)


def test_clock_map_calls_a_frame_late_after_a_latency_step_but_not_on_a_drifting_clock():
    """A link or encoder that starts delivering every frame 1 s late (stamps kept): the frames are late
    (not perceived: app/runner.py) for as long as it lasts, up to late_hold_s (10 s); a simulator clock
    falling behind the wall clock (found: 0.41x in a loaded e2e run, every frame taken for late by a
    drift-corrected baseline) is not lateness."""
    m = ClockMap(window_s=1.0)
    for k in range(40):  # 4 s on time, 20-40 ms in transport
        m.observe(k * 0.1, 100.0 + k * 0.1 + 0.02 + 0.02 * (k % 2))
    assert m.late_s < 0.05
    lates = []
    for k in range(40, 90):  # then 5 s of frames 1 s late
        m.observe(k * 0.1, 100.0 + k * 0.1 + 1.0 + 0.02)
        lates.append(m.late_s)
    assert min(lates) > 0.9
    for k in range(90, 100):  # on time again
        m.observe(k * 0.1, 100.0 + k * 0.1 + 0.03)
    assert m.late_s == 0.0
    rng = np.random.default_rng(1)
    m = ClockMap(window_s=1.0)
    for k in range(600):  # a simulator at 0.4x the wall clock's rate (a loaded machine), 30 Hz, jittery
        wall = 100.0 + k / 30.0
        m.observe(0.4 * k / 30.0, wall + rng.uniform(0.01, 0.08))
        assert m.late_s == 0.0, (k, m.late_s)


def test_a_video_step_with_the_telemetry_silent_as_long_is_a_stall_not_a_lag():
    """Found in a loaded e2e flight (the simulator at 0.6x, stalling 0.5 s at a time): each stall was a
    step in the video's offset, and 476 of 886 frames were withheld as late. A step that the telemetry
    shares (silent about as long, just before) is the vehicle's side stalling: forgiven."""
    runner = RealtimeRunner.__new__(RealtimeRunner)
    runner._tel_gaps = collections.deque([(10.0, 0.03), (10.6, 0.55), (10.63, 0.03)])
    assert runner._telemetry_stalled(10.7, 0.5)  # telemetry silent 0.55 s just before the step
    assert not runner._telemetry_stalled(12.0, 0.5)  # long after it
    runner._tel_gaps = collections.deque([(10.0 + 0.033 * k, 0.033) for k in range(30)])
    assert not runner._telemetry_stalled(10.9, 1.0)  # a lag: the telemetry flowed on


def test_a_second_sigint_lands_at_once_and_the_first_aborts():
    from app.runner_parts import SignalAborts

    calls = []
    s = SignalAborts(lambda r: calls.append(("abort", r)), lambda r: calls.append(("land now", r)))
    s._on_signal(signal.SIGTERM)
    s._on_signal(signal.SIGINT)
    s._on_signal(signal.SIGINT)
    assert [c for c, _ in calls] == ["abort", "abort", "land now"]


def test_after_the_flight_a_signal_waits_for_the_record_and_before_it_stops_the_command():
    from app.mission_cmd import FlightInterrupts

    with FlightInterrupts() as interrupts:
        with pytest.raises(KeyboardInterrupt):
            interrupts._handler(signal.SIGINT, None)  # before the flight: nothing armed, just stop
        interrupts.flying = True
        interrupts._handler(signal.SIGINT, None)  # after it: noted, ignored
        interrupts._handler(signal.SIGTERM, None)
    assert interrupts.ignored == ["SIGINT", "SIGTERM"]


def test_watchdog_replaces_a_stale_command_by_zero_and_says_so_once():
    events = []
    s = SetpointStreamer(None, lambda: 0.0, rate_hz=25.0, watchdog_s=0.3, on_event=events.append)
    fwd = VelocityBodyFrd(0.5, 0, 0, 0)
    s.set(fwd, 10.0)
    assert s.command_now(10.29) == fwd
    assert s.command_now(10.31) == VelocityBodyFrd.zero() and s.command_now(10.5) == VelocityBodyFrd.zero()
    s.set(fwd, 10.6)
    assert s.command_now(10.61) == fwd
    assert [e["kind"] for e in events] == ["watchdog", "watchdog_cleared"] and s.trips == 1
    s.set(None, 11.0)
    assert s.command_now(20.0) is None  # the autopilot flies by itself: nothing streamed
    with pytest.raises(ValueError, match="20 Hz"):
        SetpointStreamer(None, lambda: 0.0, rate_hz=10.0)


def test_a_hung_mission_step_does_not_block_the_event_loop():
    release = threading.Event()

    async def main():
        mt = MissionThread()
        call = asyncio.ensure_future(mt.call(release.wait, 5.0))
        ticks = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            await asyncio.sleep(0.01)
            ticks += 1
        busy = mt.busy_since_s is not None
        release.set()
        await call
        mt.close()
        return ticks, busy

    ticks, busy = asyncio.run(main())
    assert busy and ticks >= 15


def test_safety_reasons_are_logged_on_change_only():
    log = ReasonLog()
    r1 = [SafetyReason(Limit.CLEARANCE, "0.9 m to the hull")]
    first = log.update(0.0, r1)
    assert first["limits"] == ["clearance"] and first["reasons"] == ["clearance: 0.9 m to the hull"]
    assert log.update(0.1, [SafetyReason(Limit.CLEARANCE, "0.8 m to the hull")]) is None
    assert log.update(0.2, [])["limits"] == []


def _output(hull, *kinds):
    return MissionOutput(None, Action.NONE, [MissionEvent(1.0, k, "POSE_INDUCTION") for k in kinds], "POSE_INDUCTION",
                         hull_world_m=hull)


def test_the_hull_is_logged_once_per_change_with_the_induction_that_changed_it():
    rng = np.random.default_rng(3)
    hull = rng.uniform(-2.0, 2.0, (36, 3))
    log = HullLog()
    assert log.update(0.0, _output(None)) is None  # before the induction
    first = log.update(1.0, _output(hull, "state", "induced"))
    assert first["kind"] == "hull" and first["cause"] == "induced" and first["points"] == 36
    np.testing.assert_allclose(first["hull_world_m"], hull, atol=5e-4)  # NED metres, to the millimetre
    assert log.update(1.05, _output(hull.copy())) is None  # the same estimate again
    moved = hull + [0.3, 0.0, 0.0]
    assert log.update(2.0, _output(moved, "reinduced"))["cause"] == "reinduced"
    assert log.update(3.0, _output(moved + 0.01))["cause"] == "changed"
    assert log.update(4.0, _output(np.full((36, 3), np.nan))) is None


def _tel(mode=LinkFlightMode.HOLD, link_alive=True, battery_pct=80.0) -> VehicleTelemetry:
    return VehicleTelemetry(0.0, PoseNed(0, 0, -1, 0), (0, 0, 0), True, True, False, mode, battery_pct, link_alive)


def test_the_watcher_logs_changes_once_and_asks_for_an_emergency_in_order():
    w = TelemetryWatch(link_end_s=3.0, stall_s=2.0, max_duration_s=100.0, low_battery_pct=25.0)
    events, reason = w.step(0.0, _tel(), "TAKEOFF", None)
    assert [e["kind"] for e in events] == ["flight_mode"] and events[0]["previous"] is None and reason is None
    events, reason = w.step(1.0, _tel(LinkFlightMode.OFFBOARD, battery_pct=24.0), "SIDE_PBVS", None)
    assert [e["kind"] for e in events] == ["flight_mode", "battery_low"] and events[0]["previous"] == "hold"
    assert w.step(1.1, _tel(LinkFlightMode.OFFBOARD, battery_pct=20.0), "SIDE_PBVS", None) == ([], None)
    events, reason = w.step(2.0, _tel(LinkFlightMode.OFFBOARD, link_alive=False), "SIDE_PBVS", 2.5)
    assert [e["kind"] for e in events] == ["link_lost"] and reason == "mission stalled for 2.5 s"
    _, reason = w.step(5.0, _tel(LinkFlightMode.OFFBOARD, link_alive=False), "SIDE_PBVS", 2.5)
    assert reason == "link lost for 3.0 s"  # the link's reason comes first
    events, reason = w.step(5.5, _tel(LinkFlightMode.OFFBOARD), "SIDE_PBVS", None)
    assert [e["kind"] for e in events] == ["link_regained"] and reason is None
    assert w.step(100.5, _tel(LinkFlightMode.OFFBOARD), "SIDE_PBVS", None)[1] == "time limit 100 s"


@dataclasses.dataclass(frozen=True)
class _Result:
    frame_index: int
    stamp_s: float


def test_the_delay_line_holds_results_until_due_and_gives_the_newest():
    line = DelayLine(0.2)
    for i in range(4):
        line.push(_Result(i, 0.1 * i))
    assert line.ready(0.19) is None
    assert line.ready(0.41) == _Result(2, 0.2)  # 0, 1 and 2 were due: the newest of them
    assert len(line) == 1 and line.ready(1.0) == _Result(3, 0.30000000000000004) and line.ready(2.0) is None
    assert DelayLine(0.0).ready(0.0) is None
    with pytest.raises(ValueError, match="delay_s"):
        DelayLine(-0.1)


@pytest.mark.parametrize("delay_s, given_at", [(0.0, {0.01: 0, 0.11: 1, 0.21: 2, 0.5: 2}),
                                                (0.2, {0.01: None, 0.11: None, 0.19: None, 0.21: 0, 0.31: 1,
                                                       0.41: 2})])
def test_the_runner_gives_the_mission_results_a_simulated_latency_later(delay_s, given_at):
    """perception_delay_s (the oracle's latency) counts from the frame's nominal arrival (capture +
    video_latency_s), as in lockstep; 0 gives each result the moment it comes. Frame i is captured at
    0.1 i - 0.05 s and its result comes at 0.1 i s."""
    class Link:
        async def send_velocity_body(self, cmd):
            pass

    class Mission:
        cfg = load_mission()[1]

    clock = {"t": 0.0}
    runner = RealtimeRunner(Link(), None, None, Mission(), None, None, None, clock=lambda: clock["t"],
                            cfg=RunnerConfig(video_latency_s=0.05, perception_delay_s=delay_s))
    pushed = 0
    for t, expected in sorted(given_at.items()):
        clock["t"] = t
        while pushed <= 2 and 0.1 * pushed <= t:
            runner.delayed.push(_Result(pushed, 0.1 * pushed - 0.05))
            pushed += 1
        runner._deliver()
        assert (None if runner.detections is None else runner.detections.frame_index) == expected, t


def test_summary_parts_prefer_the_truth_and_list_every_planned_part():
    plan, _ = load_mission()
    caps = [{"part": "wheel_lf", "area_pct": 10.0, "centroid_offset": 0.02, "image": "captures/01_wheel_lf.png",
             "truth": {"area_pct": 6.0, "centroid_offset": 0.05, "converged": False}},
            {"part": "mirror_l", "area_pct": 1.1, "centroid_offset": 0.03, "image": "captures/02_mirror_l.png"}]
    parts = {p["name"]: p for p in part_entries(plan, caps)}
    assert len(parts) == 8
    assert parts["wheel_lf"]["converged"] is False and parts["wheel_lf"]["converged_source"] == "simulator"
    assert parts["mirror_l"]["converged"] is True and parts["mirror_l"]["converged_source"] == "measured"
    assert parts["headlight_l"]["converged_source"] == "not_captured"


# --- the harness: SimWorld + MAVLink face in a thread, MavsdkLink, the runner ------------------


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
    runner does not perceive (app/frame_guard.py)."""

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
    """A perception whose process dies (as if killed) on its fifth frame."""

    def __init__(self):
        self.n = 0

    def process(self, image, stamp_s, index):
        self.n += 1
        if self.n >= 5:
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
            timeout_s=45.0, video=None):
        run = RunFolder(self.tmp_path / "run", mode="realtime", car="sedan", seed=0, perception="test")
        safety = SafetyFilter(safety or SafetyConfig(drone_radius_m=0.3, min_clearance_m=0.3, min_height_m=0.3))
        camera = PinholeCamera.from_config(self.sim.camera)

        async def main():
            link = MavsdkLink(f"udpin://127.0.0.1:{self.mav_port}")
            await link.connect(timeout_s=10.0)
            size = (camera.width_px, camera.height_px)  # frames of another size are not perceived
            runner = RealtimeRunner(link, BlankVideo(size=size) if video is None else video, factory, mission, camera, safety, run, runner_cfg,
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


# --- safety paths ------------------------------------------------------------------------------


def test_the_perception_worker_dying_in_flight_lands_at_once(tmp_path):
    """FIX: a dead worker used to leave the mission hovering, then flying its waypoints on odometry and
    skipping part after part on timeouts; the runner lands instead (perception lost)."""
    f = Flight(tmp_path)

    async def die(runner, flight):
        await wait_state(runner, "STEREO_INIT")
        flight.dying = True

    summary, _ = f.fly(real_mission(f.sim), factory=DyingPerception, during=die)
    assert summary["outcome"].startswith("aborted: perception lost: the perception worker died"), summary["outcome"]
    assert f.kinds("perception_failed") and f.kinds("emergency")
    assert_landed_safely(f)


@pytest.mark.parametrize("video, factory, missing", [(SilentVideo(), blind_oracle, "no video frame"),
                                                     (None, MutePerception, "no perception result")])
def test_no_take_off_before_the_video_delivers_and_the_perception_answers(tmp_path, video, factory, missing):
    """The field finding of issue 15: a video URL that had served no frame yet, and the drone armed, took
    off and only then aborted. The take-off waits (takeoff_wait_s) and, without both, is refused."""
    f = Flight(tmp_path)
    summary, runner = f.fly(real_mission(f.sim), factory=factory, video=video,
                            runner_cfg=RunnerConfig(hover_s=0.5, takeoff_wait_s=1.5))
    outcome = summary["outcome"]
    assert outcome.startswith("not flown: ") and missing in outcome and "within 1.5 s" in outcome, outcome
    assert "not armed" in outcome and "\n" not in outcome
    assert f.kinds("takeoff_refused") and not f.kinds("action")  # no arm, no take-off asked for
    assert not f.world.port.telemetry().armed and all(s[4] for s in f.samples)  # on the ground throughout
    assert f.port.commands == [] and f.port.setpoints == []
    assert summary["mission_time_s"] is None and runner.last_out is None



def test_perception_lost_the_mission_hovers_in_place_then_gives_up_and_lands(tmp_path):
    f = Flight(tmp_path)
    _, cfg = load_mission()
    mission = real_mission(f.sim, stereo=dataclasses.replace(cfg.stereo, timeout_s=1.2, baselines_m=(0.6, 1.0)))
    summary, runner = f.fly(mission, factory=blind_oracle)
    assert summary["outcome"] == "aborted: stereo initialisation failed with every baseline"
    assert summary["frames_processed"] > 20  # the worker ran and saw nothing
    assert f.kinds("perception_ready") and not f.kinds("emergency")
    hover = f.positions_in(FlightMode.OFFBOARD)
    drift = np.ptp(hover[:, :2], axis=0).max()
    assert len(hover) > 100 and drift < 0.3, drift  # no drift while blind
    # Measured and reported (summary.json); asserted only well inside PX4's 1 s offboard-loss timeout,
    # since this machine's cores are shared (its load average reached 9 on 2 cores).
    assert 0.0 < summary["setpoint_gap_p99_ms"] < 400.0, summary["setpoint_gap_p99_ms"]
    assert_landed_safely(f)


def test_link_lost_the_runner_lands_and_ends(tmp_path):
    f = Flight(tmp_path)

    async def cut(runner, flight):
        await wait_state(runner, "STEREO_INIT")
        await asyncio.sleep(0.5)
        flight.face.mute = True

    summary, _ = f.fly(real_mission(f.sim), during=cut, runner_cfg=RunnerConfig(link_end_s=2.0, hover_s=0.5))
    assert summary["outcome"].startswith("aborted: link lost")
    assert f.kinds("link_lost")
    assert f.final_mode in (FlightMode.HOLD, FlightMode.LAND)  # the vehicle was told to hold, then land


class Script:
    """A mission double: take off, offboard, then ``commands(t_in_offboard) -> VelocityBodyFrd``;
    ``hang`` makes a step block (a controller stuck in a computation)."""

    def __init__(self, commands, flight_s: float, hull_world_m=None):
        self.plan, self.cfg = load_mission()
        self.cfg = dataclasses.replace(self.cfg, takeoff=dataclasses.replace(self.cfg.takeoff, altitude_m=ALT_M))
        self.commands, self.flight_s, self.hull = commands, flight_s, hull_world_m
        self.state, self.t_offboard, self.hang = "TAKEOFF", None, threading.Event()
        self.released = threading.Event()
        self.abort_reason = None

    def step(self, obs) -> MissionOutput:
        v = obs.vehicle
        action, cmd = Action.NONE, None
        if self.state == "TAKEOFF" and obs.time_s > 0 and not v.in_air and not v.armed:
            action = Action.TAKEOFF
            self.state = "CLIMB"
        elif self.state == "CLIMB" and v.in_air and -obs.pose.down_m > ALT_M - 0.3:
            self.state, action, cmd = "OFFBOARD", Action.START_OFFBOARD, VelocityBodyFrd.zero()
        elif self.state == "OFFBOARD":
            if not v.offboard_active:
                cmd = VelocityBodyFrd.zero()
            else:
                self.t_offboard = self.t_offboard or obs.time_s
                t = obs.time_s - self.t_offboard
                if self.hang.is_set():
                    self.released.wait(10.0)
                cmd = self.commands(t)
                if t > self.flight_s:
                    self.state, action, cmd = "LAND", Action.LAND, None
        return MissionOutput(cmd, action, [], self.state, None, None, self.hull,
                             self.state == "LAND" and not v.in_air, obs.time_s)


def test_stale_controller_the_watchdog_sends_zero_within_0_3_s(tmp_path):
    f = Flight(tmp_path)
    script = Script(lambda t: VelocityBodyFrd(0.4, 0, 0, 0), flight_s=30.0)
    hung_at = []

    async def hang(runner, flight):
        while script.t_offboard is None or runner.now() - script.t_offboard < 1.0:
            await asyncio.sleep(0.02)
        hung_at.append(time.monotonic())
        script.hang.set()

    try:
        summary, runner = f.fly(script, during=hang, runner_cfg=RunnerConfig(stall_s=1.5, hover_s=0.5))
    finally:
        script.released.set()
    assert summary["outcome"].startswith("aborted: mission stalled")
    moving = [t for t, v in f.port.setpoints if v and v[0] > 0.2]
    assert moving and moving[-1] - hung_at[0] < 0.3 + 0.06 + 0.05  # watchdog + one period + the last tick
    zeros_after = [v for t, v in f.port.setpoints if t > moving[-1]]
    assert zeros_after and all(abs(x) < 1e-9 for v in zeros_after for x in v)
    watchdog = f.kinds("watchdog")
    assert watchdog and watchdog[0]["timeout_s"] == 0.3
    assert_landed_safely(f)


def test_offboard_rejected_aborts_and_lands(tmp_path):
    f = Flight(tmp_path, refuse_offboard=True)
    summary, _ = f.fly(real_mission(f.sim))
    assert summary["outcome"].startswith("aborted: offboard rejected")
    rejected = f.kinds("offboard_rejected")
    assert rejected and "test refuses it" in rejected[0]["error"]  # the autopilot's own reason
    assert not f.positions_in(FlightMode.OFFBOARD).size
    assert_landed_safely(f)


def test_operator_abort_by_sigint_hovers_stops_offboard_and_lands(tmp_path):
    f = Flight(tmp_path)

    async def interrupt(runner, flight):
        await wait_state(runner, "STEREO_INIT")
        await asyncio.sleep(0.3)
        flight.sigint_at = time.monotonic()
        os.kill(os.getpid(), signal.SIGINT)

    summary, _ = f.fly(real_mission(f.sim), during=interrupt)
    assert summary["outcome"] == "aborted: operator abort (SIGINT)"
    assert f.port.commands[-2:] == ["HOLD", "land"], f.port.commands  # stop offboard (PX4: Hold), then land
    modes = [m for _, _, m, _, _ in f.samples]
    i_off = max(i for i, m in enumerate(modes) if m == FlightMode.OFFBOARD)
    assert set(modes[i_off + 1:]) <= {FlightMode.HOLD, FlightMode.LAND}  # never back to offboard
    hover = [v for t, v in f.port.setpoints if t > f.sigint_at + 0.1]
    assert hover and all(abs(x) < 1e-9 for v in hover for x in v)  # hovered on zero setpoints before
    assert f.samples[-1][4]  # on the ground when the runner ended
    assert_landed_safely(f)


def test_an_abort_just_after_arming_lands_the_climbing_drone(tmp_path):
    """FIX (sigterm@TAKEOFF of the real-time fault matrix): SIGTERM 1 s into the take-off, while the link
    did not say in the air yet: the runner ended and left the drone climbing. Armed counts as flying."""
    f = Flight(tmp_path)

    async def terminate(runner, flight):
        end = time.monotonic() + 20.0
        while not runner.link.telemetry().armed and time.monotonic() < end:
            await asyncio.sleep(0.02)
        os.kill(os.getpid(), signal.SIGTERM)

    summary, _ = f.fly(real_mission(f.sim), during=terminate)
    assert summary["outcome"] == "aborted: operator abort (SIGTERM)"
    assert "land" in f.port.commands, f.port.commands
    assert f.samples[-1][4] and not f.world.port.telemetry().armed  # down and disarmed when the runner ended
    assert_landed_safely(f)


def test_battery_low_the_mission_lands(tmp_path):
    f = Flight(tmp_path, sim_overrides={"battery": {"initial_pct": 20.3}})
    summary, _ = f.fly(real_mission(f.sim))
    assert summary["outcome"].startswith("aborted: battery")
    assert f.kinds("battery_low") and any(e.get("state") == "ABORT" for e in f.kinds("state"))
    assert_landed_safely(f)


def test_geofence_and_clearance_limits_hold_and_are_logged(tmp_path):
    """Fly at the car, then sideways at a fence: the filter stops both, and says why."""
    f = Flight(tmp_path)
    origin = np.array([START[0], START[1], 0.0])
    hull = f.world.car.hull_points_car_m - origin  # the true hull, in the odometry's frame
    script = Script(lambda t: VelocityBodyFrd(1.0, 0, 0, 0) if t < 4.0 else VelocityBodyFrd(0, 1.0, 0, 0),
                    flight_s=6.5, hull_world_m=hull)
    fence = SafetyConfig(drone_radius_m=0.3, min_clearance_m=0.5, min_height_m=0.3,
                         geofence_box_ned_m=(-10.0, 10.0, -10.0, 2.0))
    summary, _ = f.fly(script, safety=fence)
    limits = {lim for e in f.kinds("safety") for lim in e["limits"]}
    assert {"clearance", "geofence"} <= limits
    assert any(r.startswith("clearance") for t in f.ticks for r in t["safety"])
    flown = f.positions_in(FlightMode.OFFBOARD)
    assert (flown[:, 1] - START[1]).max() < 2.0 + 0.25  # east fence in the odometry frame, small overshoot
    assert min(s[3] for s in f.samples) > 0.15  # never near the car's true hull
    hulls = f.kinds("hull")  # the mission's hull, logged once: it never changed
    assert len(hulls) == 1 and hulls[0]["cause"] == "changed"
    np.testing.assert_allclose(hulls[0]["hull_world_m"], hull, atol=5e-4)
    assert summary["outcome"] == "completed"
    assert_landed_safely(f)
