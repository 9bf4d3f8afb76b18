"""The real-time runner and its safety paths, on the real MAVLink face + SimWorld in a thread
(as tests/integration/test_links.py), flown through MavsdkLink; each path ends in a safe state.

Scenarios: perception lost (every frame detects nothing: the mission hovers in place, gives up,
lands), link lost (telemetry stops: the runner lands and ends), stale controller (the mission
hangs: the watchdog sends zero within 0.3 s, then the runner lands), offboard rejected (abort,
land), operator abort (SIGINT: hover, stop offboard, land), battery low (the mission lands),
geofence and clearance (safety reasons logged, the limits hold). The flight harness is
tests/runner_flight.py; the runner's pieces, each alone, are tests/unit/test_runner_parts.py.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import os
import signal
import threading
import time

import numpy as np
import pytest

from app.drivers.runner_config import RunnerConfig
from control.safety import SafetyConfig
from control.types import VelocityBodyFrd
from mission.observation import Action, MissionOutput
from mission.plan import load_mission
from sitl.types import FlightMode

from runner_flight import (ALT_M, START, DyingPerception, Flight, MutePerception, SilentVideo, assert_landed_safely,
                           blind_oracle, real_mission, wait_state)


# --- safety paths ------------------------------------------------------------------------------


def test_the_perception_worker_dying_in_flight_lands_at_once(tmp_path):
    """FIX: a dead worker used to leave the mission hovering, then flying its waypoints on odometry and
    skipping part after part on timeouts; the runner lands instead (perception lost)."""
    f = Flight(tmp_path)
    flag = tmp_path / "die"

    async def die(runner, flight):
        await wait_state(runner, "STEREO_INIT")
        flag.touch()  # the worker dies on its next frame: in the air, in the stereo initialisation

    summary, _ = f.fly(real_mission(f.sim), factory=functools.partial(DyingPerception, str(flag)), during=die)
    assert summary["outcome"].startswith("aborted: perception lost: the perception worker died"), summary["outcome"]
    assert f.kinds("perception_failed") and f.kinds("emergency")
    states = [e["state"] for e in f.kinds("state")]
    assert "STEREO_INIT" in states, states  # it died in flight, not during the take-off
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


class SlowArmLink:
    """The link, with its arm acknowledged ``delay_s`` after the vehicle armed (a loaded machine)."""

    def __init__(self, link, delay_s):
        self._link, self.delay_s, self.takeoff_sent = link, delay_s, False

    def __getattr__(self, name):
        return getattr(self._link, name)

    async def arm(self):
        await self._link.arm()
        await asyncio.sleep(self.delay_s)

    async def takeoff(self, altitude_m):
        self.takeoff_sent = True
        await self._link.takeoff(altitude_m)


def test_an_abort_while_the_take_off_is_being_sent_is_not_overridden_by_it(tmp_path):
    """FIX (CI, a loaded machine): SIGTERM after the vehicle armed but before the arm's acknowledgement
    reached the take-off action; the emergency's Hold and Land went out first, then the take-off's late
    takeoff command climbed to the take-off altitude and held there. Link actions are now one at a time and the take-off, once an emergency began, is dropped."""
    f = Flight(tmp_path)
    slow = []

    async def terminate(runner, flight):
        end = time.monotonic() + 20.0
        while not runner.link.telemetry().armed and time.monotonic() < end:
            await asyncio.sleep(0.01)
        os.kill(os.getpid(), signal.SIGTERM)

    summary, _ = f.fly(real_mission(f.sim), during=terminate,
                       link_wrap=lambda link: slow.append(SlowArmLink(link, 1.0)) or slow[0])
    assert summary["outcome"] == "aborted: operator abort (SIGTERM)"
    assert not slow[0].takeoff_sent
    assert [e["action"] for e in f.kinds("action_dropped")] == ["takeoff"]
    z0 = f.samples[0][1][2]
    assert max(abs(p[2] - z0) for _, p, _, _, _ in f.samples) < 0.3  # never climbed
    assert f.samples[-1][4] and not f.world.port.telemetry().armed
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
