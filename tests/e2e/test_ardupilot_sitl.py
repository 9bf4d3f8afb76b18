"""The app against a REAL ArduPilot (ArduCopter SITL), through the app's own ``MavsdkLink``.

Runs when ``MAVINSPECT_ARDUPILOT_SITL`` names an ArduCopter SITL build (a folder with its ``run`` script;
CI sets it to ``../shared/autopilots/ardupilot-sitl`` when that exists), else every test here skips saying so.

One ArduCopter serves every test, in file order (``ardupilot.shared()``, started once: it needs ~40 s to
pass its pre-arm checks; each test connects its own link and copes with the state the one before left).
It runs with the shared build's parameters plus a downward rangefinder and no streams on the API link
(tests/conftest.py ``ARDUPILOT_TEST_PARAMS``), so the link must ask for what it reads. In order: connect,
the link recognises ArduPilot, arm and take off to the altitude given in the command; offboard (GUIDED)
body velocities move the drone the commanded way; the app's setpoint streamer zeroes a stale command and
the drone stops; setpoints cut on the wire: ArduPilot has no offboard-loss failsafe, GUIDED stops the
drone after its GUID_TIMEOUT and stays GUIDED; hold (BRAKE) keeps the drone where it is, land lands
and ArduPilot disarms; then ``python -m app.cli fly`` with ``config/fly/ardupilot_sitl.yaml``, ``sim
follow`` rendering the car 7 m ahead of where the drone landed: take-off, offboard, the CNNs see the
car, and an operator SIGINT makes it hover, BRAKE, land, and ArduPilot disarms.

The SITL keeps time with the wall clock (``--speedup 1``) but lags on a busy machine: the tests assert
directions, modes, landed and disarmed, with generous timeouts, never how fast anything happened.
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

from app.links.autopilot_modes import Autopilot
from app.links.link_mavsdk import MavsdkLink
from app.links.links import LinkFlightMode
from app.drivers.setpoints import SetpointStreamer
from control.types import VelocityBodyFrd

from ardupilot_sitl import GCS_PORT, OFFBOARD_PORT
from px4_sitl import SetpointCutRelay
from autopilot_flights import (ModeLog, _events, _spawn, _stop, _wait_until, body_velocity, describe, horizontal_speed,
                               mean_body_velocity)

pytestmark = pytest.mark.ardupilot

ROOT = Path(__file__).resolve().parents[2]
URL = f"udpin://0.0.0.0:{OFFBOARD_PORT}"
FLY_CONFIG = ROOT / "config" / "fly" / "ardupilot_sitl.yaml"
CONNECT_S = 30.0
TAKEOFF_ALT_M = 3.0  # asked in the command: not the mission's 2.5 m, nor any parameter's
LEG_TIMEOUT_S = 20.0
SPEED_M_S = 1.0
GUID_TIMEOUT_S = 3.0  # ArduCopter's default: GUIDED zeroes a velocity target this long without a new one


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


def where(link) -> str:
    return f"{describe(link.telemetry())}, ArduPilot mode {link.autopilot_mode}"


async def airborne(link) -> None:
    """Flying and holding (BRAKE): arm and take off from the ground, or hold if another mode flies it."""
    tel = link.telemetry()
    if tel.in_air and tel.armed:
        if tel.flight_mode != LinkFlightMode.HOLD:
            await link.hold()
            assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.HOLD, 15.0), where(link)
        return
    home_down = tel.pose.down_m
    await link.arm()
    await link.takeoff(TAKEOFF_ALT_M)
    ok = await link.wait_for(lambda t: home_down - t.pose.down_m > TAKEOFF_ALT_M - 0.5, 60.0)
    assert ok, f"no takeoff to ~{TAKEOFF_ALT_M} m: {where(link)}"


async def offboard(link) -> None:
    await link.start_offboard()
    assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.OFFBOARD, 10.0), where(link)
    assert link.autopilot_mode == "GUIDED", where(link)


async def leave_offboard(link) -> None:
    await link.send_velocity_body(VelocityBodyFrd.zero())
    await link.stop_offboard()
    assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.HOLD, 10.0), where(link)


async def positions_per_s(link, seconds: float = 2.0) -> float:
    """How many new positions (``stamp_s`` changes) the link got per second, sampled at 200 Hz."""
    stamps, end = set(), time.monotonic() + seconds
    while time.monotonic() < end:
        stamps.add(link.telemetry().stamp_s)
        await asyncio.sleep(0.005)
    return (len(stamps) - 1) / seconds


# --- one ArduCopter for all of these, in this order ------------------------------------------------


def test_connect_recognises_ardupilot_arms_and_takes_off_to_the_commanded_altitude(ardupilot):
    ardupilot.shared()

    async def scenario():
        async with connected() as link:
            ground = link.telemetry()
            assert link.autopilot is Autopilot.ARDUPILOT and link.autopilot.value == "ardupilot", link.autopilot
            assert ground.link_alive and ground.has_position and ground.landed and not ground.armed, where(link)
            # The API link streams nothing by itself here (MAV1_* 0): what arrives, the link asked for.
            assert not link.rate_errors, link.rate_errors
            assert await positions_per_s(link) > 5.0, "the requested LOCAL_POSITION_NED (30 Hz) did not come"
            assert ground.flight_mode not in (LinkFlightMode.UNKNOWN, LinkFlightMode.OFFBOARD), where(link)
            home_down = ground.pose.down_m
            async with ModeLog(link) as log:
                await link.arm()  # in GUIDED: the SITL starts in STABILIZE, a landing leaves LAND or BRAKE
                assert await link.wait_for(lambda t: t.armed, 10.0), where(link)
                assert link.autopilot_mode == "GUIDED", where(link)
                await link.takeoff(TAKEOFF_ALT_M)
                ok = await link.wait_for(lambda t: home_down - t.pose.down_m > TAKEOFF_ALT_M - 0.4 and t.in_air, 60.0)
                await asyncio.sleep(3.0)  # and it stays there, hovering in GUIDED
            tel = link.telemetry()
            height = home_down - tel.pose.down_m
            assert ok, f"no takeoff to ~{TAKEOFF_ALT_M} m above home: {where(link)}"
            assert abs(height - TAKEOFF_ALT_M) < 0.5 and not tel.landed, (height, where(link))
            # GUIDED during the link's own take-off is TAKEOFF, never OFFBOARD: the mission starts offboard itself
            assert LinkFlightMode.TAKEOFF in log.modes and LinkFlightMode.OFFBOARD not in log.modes, log.modes
            assert log.modes[-1] == LinkFlightMode.TAKEOFF and link.autopilot_mode == "GUIDED", (log.modes, where(link))
            # the downward rangefinder reaches the app through the DISTANCE_SENSOR stream the link asked for
            assert abs(tel.range_down_m - height) < 0.6, (tel.range_down_m, height, where(link))

    run(scenario())


def test_offboard_body_velocity_moves_the_drone_the_commanded_way(ardupilot):
    """Forward, right, up and a positive yaw rate, each sent once through MavsdkLink (MAVSDK re-sends it):
    ArduPilot's velocity estimate in the body frame goes the commanded way and not much any other way,
    and the heading turns clockwise seen from above."""
    ardupilot.shared()

    async def leg(link, cmd: VelocityBodyFrd, axis: int) -> None:
        await link.send_velocity_body(cmd)
        wanted = (cmd.forward_m_s, cmd.right_m_s, -cmd.down_m_s)[axis]
        ok = await link.wait_for(lambda t: body_velocity(t)[axis] > 0.5 * wanted, LEG_TIMEOUT_S)
        mean = await mean_body_velocity(link, 1.5) if ok else body_velocity(link.telemetry())
        await link.send_velocity_body(VelocityBodyFrd.zero())
        await link.wait_for(lambda t: horizontal_speed(t) < 0.3 and abs(t.velocity_ned_m_s[2]) < 0.2, 10.0)
        assert ok, f"{cmd}: never {0.5 * wanted:g} m/s that way in {LEG_TIMEOUT_S:g} s: {where(link)}"
        others = [abs(v) for i, v in enumerate(mean) if i != axis]
        assert mean[axis] > 0.4 * wanted and max(others) < 0.5 * mean[axis], (cmd, mean)

    async def scenario():
        async with connected() as link:
            await airborne(link)
            await offboard(link)
            await leg(link, VelocityBodyFrd(SPEED_M_S, 0.0, 0.0, 0.0), 0)
            await leg(link, VelocityBodyFrd(0.0, SPEED_M_S, 0.0, 0.0), 1)
            await leg(link, VelocityBodyFrd(0.0, 0.0, -SPEED_M_S, 0.0), 2)
            start = link.telemetry()
            await link.send_velocity_body(VelocityBodyFrd(0.0, 0.0, 0.0, math.radians(30.0)))

            def turned(t) -> float:
                return math.degrees((t.pose.yaw_rad - start.pose.yaw_rad + math.pi) % (2 * math.pi) - math.pi)

            ok = await link.wait_for(lambda t: turned(t) > 30.0, LEG_TIMEOUT_S)
            await link.send_velocity_body(VelocityBodyFrd(0.0, 0.0, 0.0, math.radians(-30.0)))  # and back
            back = await link.wait_for(lambda t: turned(t) < 5.0, LEG_TIMEOUT_S)
            await link.send_velocity_body(VelocityBodyFrd.zero())
            assert ok, f"no clockwise turn at +30 deg/s: {describe(start)} -> {where(link)}"
            assert back, f"no turn back at -30 deg/s: {describe(start)} -> {where(link)}"
            assert link.telemetry().flight_mode == LinkFlightMode.OFFBOARD, where(link)
            await leave_offboard(link)
            assert link.autopilot_mode in ("BRAKE", "LOITER"), where(link)

    run(scenario())


def test_setpoint_watchdog_zeroes_a_stale_command_and_the_drone_stops(ardupilot):
    """The app's SetpointStreamer (25 Hz, 0.3 s watchdog) drives the link; the mission's command stops
    coming (a hung mission): the streamer sends zero, the drone stops and stays in GUIDED. Without the
    watchdog MAVSDK would re-send the last forward command forever, and ArduPilot fly it."""
    ardupilot.shared()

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
                assert ok, f"the streamed command did not fly forward: {where(link)}"
                assert streamer.trips == 0 and streamer.last_sent == forward
                stalled = time.monotonic()
                # well inside GUID_TIMEOUT: the zeros stop it, not ArduPilot's own timeout
                stopped = await link.wait_for(lambda t: horizontal_speed(t) < 0.15, 15.0)
                assert stopped, f"still moving after the command went stale: {where(link)}"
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
            assert tel.flight_mode == LinkFlightMode.OFFBOARD, describe(tel)  # zeros keep GUIDED flying them
            await leave_offboard(link)

    run(scenario())


def test_setpoints_cut_on_the_wire_guided_stops_the_drone_and_stays_guided(ardupilot):
    """The link's setpoints stop reaching ArduPilot (dropped by a relay on the wire; heartbeats, commands and
    telemetry pass) while it flies forward: ArduPilot has no offboard-loss failsafe like PX4's COM_OF_LOSS_T.
    GUIDED keeps the last velocity until GUID_TIMEOUT, then stops the drone and stays in GUIDED, which the
    link still reports as OFFBOARD: the app's own watchdog and link-loss handling are what decide."""
    ardupilot.shared()

    async def scenario():
        relay = SetpointCutRelay(OFFBOARD_PORT)
        try:
            async with connected(relay.client_url) as link:
                await airborne(link)
                await offboard(link)
                await link.send_velocity_body(VelocityBodyFrd(SPEED_M_S, 0.0, 0.0, 0.0))
                ok = await link.wait_for(lambda t: body_velocity(t)[0] > 0.7, LEG_TIMEOUT_S)
                assert ok and relay.passed_setpoints > 10, (relay.passed_setpoints, where(link))
                async with ModeLog(link) as log:
                    relay.cut, cut_s = True, time.monotonic()
                    # still flying the last setpoint a moment after the cut (ArduPilot waits out GUID_TIMEOUT)
                    await asyncio.sleep(0.5 * GUID_TIMEOUT_S)
                    moving = body_velocity(link.telemetry())[0]
                    stopped = await link.wait_for(lambda t: horizontal_speed(t) < 0.15, 20.0)
                    after_s = time.monotonic() - cut_s
                tel = link.telemetry()
                assert moving > 0.7, f"stopped before GUID_TIMEOUT: {moving:.2f} m/s forward, {where(link)}"
                assert stopped, f"still moving {after_s:.1f} s after the setpoints stopped: {where(link)}"
                assert after_s > 0.9 * GUID_TIMEOUT_S, after_s
                assert relay.dropped > 5, relay.dropped  # MAVSDK kept re-sending; the wire dropped them
                assert tel.link_alive and tel.in_air and link.autopilot_mode == "GUIDED", where(link)
                assert log.modes == [LinkFlightMode.OFFBOARD], log.modes  # no failsafe mode change
                relay.cut = False
                await leave_offboard(link)
        finally:
            relay.close()

    run(scenario())


def test_hold_keeps_the_drone_in_place_then_land_and_disarm(ardupilot):
    ardupilot.shared()

    async def scenario():
        async with connected() as link:
            await airborne(link)
            await link.hold()
            assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.HOLD, 10.0), where(link)
            assert link.autopilot_mode in ("BRAKE", "LOITER"), where(link)
            held = link.telemetry()
            await asyncio.sleep(3.0)
            tel = link.telemetry()
            drift = math.dist((held.pose.north_m, held.pose.east_m, held.pose.down_m),
                              (tel.pose.north_m, tel.pose.east_m, tel.pose.down_m))
            assert drift < 0.5 and tel.in_air and tel.flight_mode == LinkFlightMode.HOLD, (drift, where(link))
            await link.land()
            assert await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.LAND, 10.0), where(link)
            landed = await link.wait_for(lambda t: t.landed and not t.in_air, 90.0)
            assert landed, where(link)
            disarmed = await link.wait_for(lambda t: not t.armed, 30.0)  # ArduPilot disarms after touchdown
            assert disarmed, where(link)

    run(scenario())


# --- `mavinspect fly` on the same ArduCopter ---------------------------------------------------------


def test_fly_on_ardupilot_sees_the_rendered_car_and_sigint_hovers_lands_and_disarms(ardupilot, tmp_path):
    """``python -m app.cli fly`` (the CNNs, config/fly/ardupilot_sitl.yaml) against the ArduCopter the tests
    above landed, the car rendered by ``sim follow`` 7 m ahead of where it stands: take-off (GUIDED), offboard,
    a stereo pair of the CNN's keypoints on the rendered frames; then SIGINT: hover, BRAKE, LAND, disarmed."""
    sitl = ardupilot.shared()

    async def pose():
        async with connected() as link:
            assert await link.wait_for(lambda t: t.landed and not t.armed, 30.0), where(link)
            return link.telemetry().pose

    p = run(pose())
    yaw = p.yaw_rad
    car_at = f"{p.north_m + 7.0 * math.cos(yaw):.2f},{p.east_m + 7.0 * math.sin(yaw):.2f},{math.degrees(yaw):.1f}"
    follow_log, fly_log, run_dir = tmp_path / "follow.log", tmp_path / "fly.log", tmp_path / "run"
    follow = _spawn(["sim", "follow", "--mavlink", f"udpin:0.0.0.0:{GCS_PORT}", "--car", "sedan",
                     "--car-at", car_at, "--video-port", "0"], follow_log)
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
        # POSE_INDUCTION follows STEREO_INIT once two views a baseline apart share enough of the CNN's confident
        # keypoints: the networks see the car rendered from ArduPilot's pose.
        stereo = _wait_until(lambda: "POSE_INDUCTION" in states(), 60.0, fly)
        fly.send_signal(signal.SIGINT)
        code = fly.wait(120.0)
        out = fly_log.read_text()
        record = json.loads((run_dir / "run.json").read_text())
        events = _events(events_path)
        assert code == 1 and record["complete"] and record["outcome"] == "aborted: operator abort (SIGINT)", \
            out[-3000:]
        modes_before = [e["mode"] for e in events if e["kind"] == "flight_mode"]
        assert "takeoff" in modes_before and "offboard" in modes_before, modes_before
        emergency = next(i for i, e in enumerate(events) if e["kind"] == "emergency")
        acts = [e for e in events[emergency:] if e["kind"] == "action"]
        assert [e["action"] for e in acts] == ["hold", "land"], acts  # leave offboard (ArduPilot: BRAKE), land
        hovered_s = acts[0]["t_s"] - events[emergency]["t_s"]  # on zero setpoints, RunnerConfig.hover_s
        assert hovered_s > 0.9, hovered_s
        modes = [e["mode"] for e in events[emergency:] if e["kind"] == "flight_mode"]
        assert "land" in modes and "offboard" not in modes[modes.index("land"):], modes
        assert stereo, f"the CNN never found the rendered car's keypoints in a stereo pair: {states()}"

        async def on_the_ground():  # fly has exited and freed the API port: look with our own link
            async with connected() as link:
                ok = await link.wait_for(lambda t: t.landed and not t.armed, 30.0)
                return ok, where(link)

        ok, tel = run(on_the_ground())
        assert ok, f"not landed and disarmed after fly ended: {tel}"
        follow_out = follow_log.read_text()
        assert sitl.alive() and "collision with the car" not in follow_out, follow_out[-2000:]
    finally:
        if fly is not None:
            _stop(fly)
        _stop(follow)
