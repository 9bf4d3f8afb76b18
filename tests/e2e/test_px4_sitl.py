"""The app against a REAL PX4 (SITL with its SIH quadrotor), through the app's own ``MavsdkLink``.

Runs when ``MAVINSPECT_PX4_SITL`` names a PX4 SIH build (a folder with its ``run`` script; CI sets it
to ``../shared/autopilots/px4-sih`` when that exists), else every test here skips saying so.

One PX4 serves the first six tests, in file order (``px4.shared()``; each test connects its own
link and copes with the state the one before left: landed, holding or returning): it runs with the
SITL's estimator parameters (EKF2 tuned to SIH's IMU noise); connect, arm
and take off to PX4's MIS_TAKEOFF_ALT; offboard body velocities move the drone the commanded way;
the app's setpoint streamer zeroes a stale command and the drone stops (still in offboard);
setpoints cut on the wire make PX4 leave offboard after COM_OF_LOSS_T and the link reports the
new mode; land and auto-disarm. The last test starts a fresh PX4 and flies ``python -m app.cli fly``
with ``config/fly/px4_sitl.yaml`` against it, ``sim follow`` rendering the car from PX4's pose:
the CNNs find the rendered car's keypoints in a stereo pair, then an operator SIGINT makes
it hover, Hold, land, and PX4 disarms.

PX4's lockstep runs at 0.6-1.0x real time on a busy machine: the tests assert directions, modes,
landed and disarmed, with generous timeouts, never how fast anything happened in wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
import signal
import time
from pathlib import Path

import pytest

from app.links.link_mavsdk import MavsdkLink
from app.links.links import LinkFlightMode
from app.drivers.setpoints import SetpointStreamer
from app.links.telemetry import VehicleTelemetry
from control.types import VelocityBodyFrd

from autopilot_flights import (ModeLog, _events, _spawn, _stop, _wait_until, body_velocity, describe, horizontal_speed,
                               mean_body_velocity)
from px4_sitl import GCS_PORT, OFFBOARD_PORT, SetpointCutRelay, read_px4_params
from sitl.autopilot.px4_build import SIH_ESTIMATOR_PARAMS

pytestmark = pytest.mark.px4

ROOT = Path(__file__).resolve().parents[2]
URL = f"udpin://0.0.0.0:{OFFBOARD_PORT}"
FLY_CONFIG = ROOT / "config" / "fly" / "px4_sitl.yaml"
CONNECT_S = 30.0
PX4_TAKEOFF_ALT_M = 2.5  # MIS_TAKEOFF_ALT of the SIH airframe (shared/autopilots/px4-sih/README.md)
COM_OF_LOSS_T_S = 1.0  # PX4's default offboard-loss timeout (the SIH airframe keeps it)
LEG_TIMEOUT_S = 20.0
SPEED_M_S = 1.0


def run(coro, timeout_s: float = 180.0):
    """Run one scenario on a fresh event loop, with an overall limit (a hung link fails, not hangs)."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@contextlib.asynccontextmanager
async def connected(url: str = URL):
    link = MavsdkLink(url)
    await link.connect(timeout_s=CONNECT_S)
    try:
        yield link
    finally:
        await link.close()


def body_delta(t0: VehicleTelemetry, t1: VehicleTelemetry) -> tuple[float, float, float, float]:
    """(forward, right, up) metres in the body frame at ``t0``'s heading, and yaw change in degrees."""
    dn, de = t1.pose.north_m - t0.pose.north_m, t1.pose.east_m - t0.pose.east_m
    c, s = math.cos(t0.pose.yaw_rad), math.sin(t0.pose.yaw_rad)
    dyaw = math.degrees((t1.pose.yaw_rad - t0.pose.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
    return c * dn + s * de, -s * dn + c * de, t1.altitude_m - t0.altitude_m, dyaw


async def airborne(link) -> None:
    """Flying and holding: arm and take off from the ground, or Hold if another mode flies it."""
    tel = link.telemetry()
    if tel.in_air and tel.armed:
        if tel.flight_mode != LinkFlightMode.HOLD:
            await link.hold()
            assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.HOLD, 15.0), describe(tel)
        return
    home_down = tel.pose.down_m
    await link.arm()
    await link.takeoff()
    ok = await link.wait_for(lambda t: home_down - t.pose.down_m > PX4_TAKEOFF_ALT_M - 0.5
                             and t.flight_mode == LinkFlightMode.HOLD, 60.0)
    assert ok, f"no takeoff to ~{PX4_TAKEOFF_ALT_M} m then Hold: {describe(link.telemetry())}"


async def offboard(link) -> None:
    await link.start_offboard()
    assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.OFFBOARD, 10.0), \
        describe(link.telemetry())


async def leave_offboard(link) -> None:
    await link.send_velocity_body(VelocityBodyFrd.zero())
    await link.stop_offboard()
    assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.HOLD, 10.0), describe(link.telemetry())


# --- one PX4 for these, in this order ----------------------------------------------------------


def test_the_sitl_starts_with_ekf2_tuned_to_sih_imu_noise(px4):
    """Px4Sitl hands PX4 the SITL-only estimator parameters (PX4_PARAM_<name> at boot): with EKF2's
    defaults SIH's drone wanders at ~0.3 m/s while PX4 believes it hovers (sitl/autopilot/px4_build.py)."""
    px4.shared()
    values = read_px4_params(sorted(SIH_ESTIMATOR_PARAMS))
    assert set(values) == set(SIH_ESTIMATOR_PARAMS), f"PX4 did not answer for {set(SIH_ESTIMATOR_PARAMS) - set(values)}"
    for name, wanted in SIH_ESTIMATOR_PARAMS.items():
        assert values[name] == pytest.approx(wanted, rel=1e-6), (name, values[name])


def test_connect_arm_and_take_off_to_the_takeoff_altitude(px4):
    px4.shared()

    async def scenario():
        async with connected() as link:
            ground = link.telemetry()
            assert ground.link_alive and ground.has_position and ground.landed and not ground.armed, describe(ground)
            # Heights count from where it rests (home): PX4's EKF origin need not be the ground (on a loaded
            # machine SIH's altitude estimate drifted 0.84 m before arming), and PX4 climbs above home.
            home_down = ground.pose.down_m
            async with ModeLog(link) as log:
                await link.arm()
                assert await link.wait_for(lambda t: t.armed, 10.0), describe(link.telemetry())
                await link.takeoff()
                ok = await link.wait_for(lambda t: home_down - t.pose.down_m > PX4_TAKEOFF_ALT_M - 0.5
                                         and t.flight_mode == LinkFlightMode.HOLD, 60.0)
            tel = link.telemetry()
            height = home_down - tel.pose.down_m
            assert ok, f"no takeoff to ~{PX4_TAKEOFF_ALT_M} m above home then Hold: {describe(tel)}"
            assert tel.in_air and not tel.landed and height < PX4_TAKEOFF_ALT_M + 1.0, describe(tel)
            assert LinkFlightMode.TAKEOFF in log.modes and log.modes[-1] == LinkFlightMode.HOLD, log.modes
            # PX4's downward distance sensor reaches the app (the safety floor's height uses it)
            assert abs(tel.range_down_m - height) < 0.6, (tel.range_down_m, height, describe(tel))

    run(scenario())


def test_offboard_body_velocity_moves_the_drone_the_commanded_way(px4):
    """Forward, right, up and a positive yaw rate, each sent once through MavsdkLink (MAVSDK re-sends
    it): PX4's velocity estimate in the body frame goes the commanded way and not much any other way,
    and the heading turns clockwise seen from above."""
    px4.shared()

    async def leg(link, cmd: VelocityBodyFrd, axis: int) -> tuple[float, float, float]:
        await link.send_velocity_body(cmd)
        wanted = (cmd.forward_m_s, cmd.right_m_s, -cmd.down_m_s)[axis]
        ok = await link.wait_for(lambda t: body_velocity(t)[axis] > 0.5 * wanted, LEG_TIMEOUT_S)
        mean = await mean_body_velocity(link, 1.5) if ok else body_velocity(link.telemetry())
        await link.send_velocity_body(VelocityBodyFrd.zero())
        await link.wait_for(lambda t: horizontal_speed(t) < 0.3 and abs(t.velocity_ned_m_s[2]) < 0.2, 10.0)
        assert ok, f"{cmd}: never {0.5 * wanted:g} m/s that way in {LEG_TIMEOUT_S:g} s: {describe(link.telemetry())}"
        others = [abs(v) for i, v in enumerate(mean) if i != axis]
        assert mean[axis] > 0.4 * wanted and max(others) < 0.5 * mean[axis], (cmd, mean)
        return mean

    async def scenario():
        async with connected() as link:
            await airborne(link)
            await offboard(link)
            await leg(link, VelocityBodyFrd(SPEED_M_S, 0.0, 0.0, 0.0), 0)
            await leg(link, VelocityBodyFrd(0.0, SPEED_M_S, 0.0, 0.0), 1)
            await leg(link, VelocityBodyFrd(0.0, 0.0, -SPEED_M_S, 0.0), 2)
            start = link.telemetry()
            await link.send_velocity_body(VelocityBodyFrd(0.0, 0.0, 0.0, math.radians(30.0)))
            turned = await link.wait_for(lambda t: body_delta(start, t)[3] > 30.0, LEG_TIMEOUT_S)
            await link.send_velocity_body(VelocityBodyFrd.zero())
            assert turned, f"no clockwise turn at +30 deg/s: {describe(start)} -> {describe(link.telemetry())}"
            await leave_offboard(link)

    run(scenario())


def test_setpoint_watchdog_zeroes_a_stale_command_and_the_drone_stops(px4):
    """The app's SetpointStreamer (25 Hz, 0.3 s watchdog) drives the link; the mission's command stops
    coming (a hung mission): the streamer sends zero, the drone stops and stays in offboard. Without
    the watchdog MAVSDK would re-send the last forward command forever."""
    px4.shared()

    async def scenario():
        async with connected() as link:
            await airborne(link)
            await offboard(link)
            events = []
            streamer = SetpointStreamer(link.send_velocity_body, time.monotonic, 25.0, 0.3, on_event=events.append)
            task = asyncio.create_task(streamer.run())
            try:
                forward = VelocityBodyFrd(SPEED_M_S, 0.0, 0.0, 0.0)

                async def fresh_commands():
                    while True:
                        streamer.set(forward, time.monotonic())
                        await asyncio.sleep(0.05)

                feeder = asyncio.create_task(fresh_commands())
                ok = await link.wait_for(lambda t: body_velocity(t)[0] > 0.5, LEG_TIMEOUT_S)
                feeder.cancel()  # the mission hangs: its last command ages
                assert ok, f"the streamed command did not fly forward: {describe(link.telemetry())}"
                assert streamer.trips == 0 and streamer.last_sent == forward
                stalled = time.monotonic()
                stopped = await link.wait_for(lambda t: horizontal_speed(t) < 0.15, 15.0)
                assert stopped, f"still moving after the command went stale: {describe(link.telemetry())}"
                assert streamer.trips == 1 and streamer.last_sent == VelocityBodyFrd.zero(), events
                after = await mean_body_velocity(link, 2.0)  # and stays stopped
                tel = link.telemetry()
            finally:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            trip = [e for e in events if e["kind"] == "watchdog"]
            assert len(trip) == 1 and trip[0]["t_s"] - stalled < 1.0, events
            assert abs(after[0]) < 0.2 and math.hypot(after[0], after[1]) < 0.25, (after, describe(tel))
            assert tel.flight_mode == LinkFlightMode.OFFBOARD, describe(tel)  # zeros keep offboard alive
            await leave_offboard(link)

    run(scenario())


def test_setpoints_cut_on_the_wire_make_px4_leave_offboard_and_the_link_reports_it(px4):
    """The link's setpoints stop reaching PX4 (dropped by a relay on the wire; heartbeats and telemetry
    pass): after COM_OF_LOSS_T PX4's failsafe leaves offboard, and MavsdkLink reports the new mode."""
    px4.shared()

    async def scenario():
        relay = SetpointCutRelay()
        try:
            async with connected(relay.client_url) as link:
                await airborne(link)
                await offboard(link)
                await asyncio.sleep(1.0)  # a second in offboard on zero setpoints, through the relay
                assert link.telemetry().flight_mode == LinkFlightMode.OFFBOARD and relay.passed_setpoints > 10
                async with ModeLog(link) as log:
                    relay.cut, cut_s = True, time.monotonic()
                    left = await link.wait_for(lambda t: t.flight_mode != LinkFlightMode.OFFBOARD, 20.0)
                    after_s = time.monotonic() - cut_s
                tel = link.telemetry()
                assert left, f"PX4 stayed in offboard {after_s:.1f} s without setpoints: {describe(tel)}"
                # PX4 waits out its loss timeout (simulated time never runs ahead of the wall clock)
                assert after_s > 0.9 * COM_OF_LOSS_T_S, after_s
                assert relay.dropped > 5, relay.dropped  # MAVSDK kept re-sending: the autopilot ended offboard
                assert tel.link_alive and tel.in_air, describe(tel)
                assert log.modes[0] == LinkFlightMode.OFFBOARD and tel.flight_mode in (
                    LinkFlightMode.RETURN, LinkFlightMode.HOLD, LinkFlightMode.LAND), log.modes
                texts = [text for t, text in link.status_texts if t >= cut_s]
                assert any("failsafe" in text.lower() for text in texts), texts
        finally:
            relay.close()

    run(scenario())


def test_land_and_auto_disarm(px4):
    px4.shared()

    async def scenario():
        async with connected() as link:
            await airborne(link)
            await link.land()
            assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.LAND, 10.0), \
                describe(link.telemetry())
            landed = await link.wait_for(lambda t: t.landed and not t.in_air, 90.0)
            assert landed, describe(link.telemetry())
            disarmed = await link.wait_for(lambda t: not t.armed, 30.0)  # PX4's COM_DISARM_LAND
            assert disarmed, describe(link.telemetry())

    run(scenario())


# --- `mavinspect fly` on a fresh PX4 ---------------------------------------------------------


def test_fly_on_px4_sees_the_rendered_car_and_sigint_hovers_lands_and_disarms(px4, tmp_path):
    """``python -m app.cli fly`` (the CNNs, config/fly/px4_sitl.yaml) against a fresh PX4, the car
    rendered by ``sim follow`` 7 m ahead: take-off, offboard, a stereo pair of the CNN's keypoints on
    the rendered frames; then SIGINT: hover, Hold, land, and PX4 disarms."""
    fresh = px4.fresh()
    follow_log, fly_log, run_dir = tmp_path / "follow.log", tmp_path / "fly.log", tmp_path / "run"
    follow = _spawn(["sim", "follow", "--mavlink", f"udpin:0.0.0.0:{GCS_PORT}", "--car", "sedan",
                     "--car-at", "7,0,0", "--video-port", "0"], follow_log)
    fly = None
    try:
        url = _wait_until(lambda: (m := re.search(r"(http://\S+/video)", follow_log.read_text())) and m.group(1),
                          60.0, follow)
        assert url, follow_log.read_text()
        fly = _spawn(["fly", "--connect", URL, "--video", url, "--mjpeg", "--config", str(FLY_CONFIG),
                      "--out", str(run_dir)], fly_log)
        events_path = run_dir / "events.jsonl"

        def states():
            return [e["state"] for e in _events(events_path) if e["kind"] == "state"]

        in_offboard = _wait_until(lambda: "STEREO_INIT" in states(), 120.0, fly)
        assert in_offboard, f"no offboard flight: {states()}\n{fly_log.read_text()[-3000:]}"
        # POSE_INDUCTION follows STEREO_INIT once two views a baseline apart share enough of the CNN's
        # confident keypoints: the networks see the car rendered from PX4's pose. (Whether the induction
        # then fits is not asserted: on SIH one try in four failed all three baselines and landed.)
        stereo = _wait_until(lambda: "POSE_INDUCTION" in states(), 60.0, fly)
        fly.send_signal(signal.SIGINT)
        code = fly.wait(120.0)
        out = fly_log.read_text()
        record = json.loads((run_dir / "run.json").read_text())
        events = _events(events_path)
        assert code == 1 and record["complete"] and record["outcome"] == "aborted: operator abort (SIGINT)", \
            out[-3000:]
        emergency = next(i for i, e in enumerate(events) if e["kind"] == "emergency")
        acts = [e for e in events[emergency:] if e["kind"] == "action"]
        assert [e["action"] for e in acts] == ["hold", "land"], acts  # leave offboard (PX4: Hold), land
        hovered_s = acts[0]["t_s"] - events[emergency]["t_s"]  # on zero setpoints, RunnerConfig.hover_s
        assert hovered_s > 0.9, hovered_s
        modes = [e["mode"] for e in events[emergency:] if e["kind"] == "flight_mode"]
        assert "land" in modes and "offboard" not in modes[modes.index("land"):], modes
        assert stereo, f"the CNN never found the rendered car's keypoints in a stereo pair: {states()}"

        async def on_the_ground():  # fly has exited and freed the offboard port: look with our own link
            async with connected() as link:
                ok = await link.wait_for(lambda t: t.landed and not t.armed, 30.0)
                return ok, describe(link.telemetry())

        ok, tel = run(on_the_ground())
        assert ok, f"not landed and disarmed after fly ended: {tel}"
        follow_out = follow_log.read_text()
        assert fresh.alive() and "collision with the car" not in follow_out, follow_out[-2000:]
    finally:
        if fly is not None:
            _stop(fly)
        _stop(follow)
