"""Lockstep and real time are one program: the same recorded inputs give the same commands.

A short lockstep flight (suv_a's front, oracle perception, 320x240) records what its tick core
was given each tick (telemetry, detections, the odometry at their capture, dt). The real-time
runner (app/drivers/runner.py), with a fresh mission, is then ticked on those very inputs: its link
reports the recorded telemetry, its newest detections are the recorded ones, its pose history
answers the recorded pose at capture. Every tick's state, raw and filtered command, safety
reasons and action must be the same as in lockstep, exactly.
"""

from __future__ import annotations

import asyncio
import io

import numpy as np
import pytest

from app.drivers import lockstep
from app.drivers.lockstep import default_safety, restrict_sides, run_lockstep
from app.report.runlog import RunFolder, read_jsonl
from app.drivers.runner import RealtimeRunner
from app.drivers.runner_parts import MissionThread
from app.drivers.status import StatusLine
from app.drivers.tick_core import TickCore
from config import load_sim_config, replace_from_dict
from control.geometry import PinholeCamera
from control.safety import SafetyFilter
from mission.machine import Mission
from mission.observation import Action
from mission.plan import load_mission
from mission.wiring import controllers_from_control

pytestmark = pytest.mark.slow

SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0, "rate_hz": 10.0}
CAR, SEED, START = "suv_a", 1, (7.0, 0.5, float(np.pi))


class RecordedLink:
    """A VehicleLink that reports the telemetry of the tick being replayed; its commands succeed."""

    def __init__(self):
        self.tel = None

    def telemetry(self):
        return self.tel

    async def _ok(self, *args):
        pass

    arm = takeoff = start_offboard = stop_offboard = hold = land = return_to_launch = send_velocity_body = _ok


class RecordedPose:
    """The runner's pose history, answering the recorded odometry at the detections' capture."""

    def __init__(self):
        self.pose = None

    def at(self, t_s):
        return self.pose


@pytest.fixture(scope="module")
def lockstep_flight(tmp_path_factory):
    inputs, results = [], []
    step = TickCore.step

    def recording(self, t):
        r = step(self, t)
        inputs.append(t)
        results.append(r)
        return r

    mp = pytest.MonkeyPatch()
    mp.setattr(TickCore, "step", recording)
    try:
        out = tmp_path_factory.mktemp("lockstep")
        summary = run_lockstep(CAR, SEED, out_dir=out, sides=("front",), camera=SMALL_CAMERA, max_time_s=45.0,
                               start=START)
    finally:
        mp.undo()
    return inputs, results, summary, out


def realtime_replay(inputs, tmp_path):
    sim = replace_from_dict(load_sim_config(), {"camera": SMALL_CAMERA})
    plan, mcfg = load_mission()
    plan = restrict_sides(plan, ("front",))
    camera = PinholeCamera.from_config(sim.camera)
    mission = Mission(plan, mcfg, camera, controllers_from_control(camera, sim.camera), seed=SEED)
    run = RunFolder(tmp_path / "rt", mode="realtime", car=CAR, seed=SEED, perception="oracle")
    link, now = RecordedLink(), [0.0]
    runner = RealtimeRunner(link, None, None, mission, camera, SafetyFilter(default_safety(sim)), run,
                            status=StatusLine(io.StringIO()), clock=lambda: now[0])
    runner.history = RecordedPose()
    commands, acted = [], []
    act = runner._act

    async def recording_act(action):
        acted.append(action)
        await act(action)

    runner._act = recording_act

    async def main():
        runner.mission_thread = MissionThread()
        try:
            for t in inputs:
                now[0] = runner.t0 + t.t_s
                link.tel, runner.detections, runner.history.pose = t.tel, t.detections, t.pose_at_capture
                await runner._tick(t.t_s, t.dt_s)
                await asyncio.sleep(0)  # let the action task run
                commands.append(runner.streamer.command_now(t.t_s))
        finally:
            runner.mission_thread.close()

    asyncio.run(main())
    run.finish("completed")
    return read_jsonl(run.path / "ticks.jsonl"), commands, acted


def test_the_lockstep_flight_reached_part_ibvs(lockstep_flight):
    inputs, results, summary, _ = lockstep_flight
    states = {r.out.state for r in results}
    assert {"TAKEOFF", "STEREO_INIT", "PART_IBVS"} <= states, states
    assert len(inputs) > 400


def test_the_same_inputs_give_the_same_commands_in_both_drivers(lockstep_flight, tmp_path):
    inputs, results, _, out = lockstep_flight
    rt_ticks, rt_commands, rt_actions = realtime_replay(inputs, tmp_path)
    ls_ticks = read_jsonl(out / "ticks.jsonl")
    assert len(rt_ticks) == len(ls_ticks) == len(results)
    for ls, rt, r, cmd in zip(ls_ticks, rt_ticks, results, rt_commands):
        for key in ("t_s", "state", "part", "pose_ned", "cmd", "cmd_raw", "feature_error", "servo", "safety",
                    "range_height_m", "range_ahead_m", "frame_index", "pose_at_capture", "vehicle"):
            assert rt[key] == ls[key], (ls["t_s"], key, ls[key], rt[key])
        expected = None if r.command is None else r.command.as_array().tolist()
        assert (None if cmd is None else cmd.as_array().tolist()) == expected, ls["t_s"]
    actions = [r.action for r in results if r.action is not Action.NONE]
    assert rt_actions == actions and {Action.TAKEOFF, Action.START_OFFBOARD} <= set(actions)


def test_a_different_input_gives_a_different_command(lockstep_flight, tmp_path):
    """The comparison can fail: the real-time runner fed a shifted odometry commands otherwise."""
    import dataclasses

    inputs, _, _, out = lockstep_flight
    shifted = [dataclasses.replace(t, tel=dataclasses.replace(
        t.tel, pose=dataclasses.replace(t.tel.pose, north_m=t.tel.pose.north_m + 0.3))) for t in inputs]
    rt_ticks, _, _ = realtime_replay(shifted, tmp_path)
    ls_ticks = read_jsonl(out / "ticks.jsonl")
    assert any(rt["cmd"] != ls["cmd"] for ls, rt in zip(ls_ticks, rt_ticks))


def test_lockstep_and_real_time_share_their_constants():
    from app.drivers.runner_config import RunnerConfig
    from app.drivers.setpoints import SETPOINT_HZ, WATCHDOG_S
    from app.drivers.tick_core import KEEP_FRAMES, TICK_HZ

    cfg = RunnerConfig()
    assert (cfg.tick_hz, cfg.setpoint_hz, cfg.watchdog_s, cfg.keep_frames) == (TICK_HZ, SETPOINT_HZ, WATCHDOG_S,
                                                                               KEEP_FRAMES)
    assert lockstep.MISSION_DT_S == 1.0 / TICK_HZ
