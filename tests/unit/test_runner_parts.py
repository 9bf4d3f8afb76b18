"""The real-time runner's pieces, each alone (app/drivers/runner_parts.py, app/drivers/setpoints.py, app/drivers/pose_history.py,
app/drivers/mission_tick.py, app/drivers/stream_guards.py): the pose at a frame's capture time, the frame clock's offset, the command
watchdog, a hung mission step, the safety reasons and the hull logged on change, the telemetry
watcher's emergencies, the perception results' simulated latency and the summary's parts. The flights
on the real MAVLink face are tests/e2e/test_runner.py.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import math
import signal
import threading
import time

import numpy as np
import pytest

from app.drivers.mission_tick import HullLog, ReasonLog, part_entries
from app.drivers.pose_history import PoseHistory
from app.drivers.runner import RealtimeRunner
from app.drivers.runner_config import RunnerConfig
from app.drivers.runner_parts import ClockMap, DelayLine, MissionThread, TelemetryWatch
from app.drivers.setpoints import SetpointStreamer
from app.drivers.stream_guards import StreamGuards
from app.links.telemetry import LinkFlightMode, VehicleTelemetry
from control.safety import Limit, SafetyReason
from control.types import PoseNed, VelocityBodyFrd
from mission.observation import Action, MissionEvent, MissionOutput
from mission.plan import load_mission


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
    (not perceived: app/drivers/stream_guards.py) for as long as it lasts, up to late_hold_s (10 s); a simulator clock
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
    guards = StreamGuards.__new__(StreamGuards)
    guards._tel_gaps = collections.deque([(10.0, 0.03), (10.6, 0.55), (10.63, 0.03)])
    assert guards._telemetry_stalled(10.7, 0.5)  # telemetry silent 0.55 s just before the step
    assert not guards._telemetry_stalled(12.0, 0.5)  # long after it
    guards._tel_gaps = collections.deque([(10.0 + 0.033 * k, 0.033) for k in range(30)])
    assert not guards._telemetry_stalled(10.9, 1.0)  # a lag: the telemetry flowed on


def test_a_second_sigint_lands_at_once_and_the_first_aborts():
    from app.drivers.runner_parts import SignalAborts

    calls = []
    s = SignalAborts(lambda r: calls.append(("abort", r)), lambda r: calls.append(("land now", r)))
    s._on_signal(signal.SIGTERM)
    s._on_signal(signal.SIGINT)
    s._on_signal(signal.SIGINT)
    assert [c for c, _ in calls] == ["abort", "abort", "land now"]


def test_after_the_flight_a_signal_waits_for_the_record_and_before_it_stops_the_command():
    from app.cli.mission_cmd import FlightInterrupts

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
