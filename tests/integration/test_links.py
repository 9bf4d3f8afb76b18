"""One contract for every ``VehicleLink``: MavsdkLink (real MAVSDK over UDP to the simulator's
MAVLink face, SimWorld stepped in a real-time thread) and SimLink (in-process lockstep).

Connect, arm, take off and wait for the altitude, refuse a return before
arming (with the autopilot's reason), start offboard, fly forward and see the odometry
move forward, turn at a yaw rate, stop offboard -> HOLD, restart offboard and
let the setpoints stop (cut on the vehicle's side, since both links re-send the
last setpoint by themselves): the autopilot's offboard-loss failsafe shows as a
flight-mode change; then land and see the auto-disarm.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket

import numpy as np
import pytest

from app.links.link_mavsdk import MavsdkLink
from app.links.link_sim import SimLink
from app.links.links import CommandDenied, LinkConnectError, LinkFlightMode, OffboardRejected
from app.links.telemetry import VehicleTelemetry
from config import load_sim_config
from config.schema import MavlinkConfig
from control.types import VelocityBodyFrd
from sitl.mavlink.mavlink_face import MavlinkFace
from sitl.physics.world import SimWorld

from fake_autopilot import RealtimeLoop

TAKEOFF_ALT_M = 1.5
FORWARD_M_S, FORWARD_S = 1.0, 2.0
YAW_RATE_RAD_S, YAW_S = math.radians(45.0), 2.0


class GatedPort:
    """``world.port`` with a switch that drops offboard setpoints (a link that stops delivering them)."""

    def __init__(self, port):
        self._port = port
        self.cut = False

    def __getattr__(self, name):
        return getattr(self._port, name)

    def offboard_setpoint(self, now_s, setpoint) -> None:
        if not self.cut:
            self._port.offboard_setpoint(now_s, setpoint)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def new_world() -> SimWorld:
    return SimWorld(load_sim_config(), "sedan", start=(-8.0, 0.0, 0.0), seed=0, render=False)


def world_stepper(world: SimWorld):
    def step(wall_s: float) -> float:
        world.advance_to(wall_s)
        return world.time_s
    return step


async def fly_for(link, cmd: VelocityBodyFrd, duration_s: float) -> VehicleTelemetry:
    """Send ``cmd`` once and let the link's re-sending fly it for ``duration_s`` of the link's clock."""
    await link.send_velocity_body(cmd)
    await link.wait_for(lambda t: False, duration_s)
    return link.telemetry()


def mode_is(mode: LinkFlightMode):
    return lambda t: t.flight_mode == mode


async def contract(link, gate: GatedPort) -> dict:
    r: dict = {}
    await link.connect(timeout_s=10.0)
    t = link.telemetry()
    r["connected"] = (t.link_alive, t.armed, t.landed)
    assert await link.wait_for(lambda t: math.isfinite(t.fresh_range_m), 3.0)  # the downward rangefinder
    # and the forward ranger, a second DISTANCE_SENSOR instance: MAVSDK hands both to the one subscription
    assert await link.wait_for(lambda t: math.isfinite(t.fresh_range_forward_m), 3.0)
    r["range_on_ground"] = link.telemetry().fresh_range_m
    r["range_forward_on_ground"] = link.telemetry().fresh_range_forward_m
    with pytest.raises(CommandDenied) as denied:
        await link.return_to_launch()  # no home before arming
    r["rtl_denied"] = str(denied.value)
    await link.arm()
    assert await link.wait_for(lambda t: t.armed, 3.0)
    await link.takeoff(altitude_m=TAKEOFF_ALT_M)
    r["reached_altitude"] = await link.wait_for(lambda t: t.altitude_m > 0.95 * TAKEOFF_ALT_M, 10.0)
    r["in_air"] = link.telemetry().in_air or await link.wait_for(lambda t: t.in_air, 2.0)
    await link.wait_for(lambda t: False, 0.3)
    t = link.telemetry()
    r["range_in_air"] = (t.fresh_range_m, t.altitude_m)

    await link.start_offboard()
    r["offboard"] = await link.wait_for(mode_is(LinkFlightMode.OFFBOARD), 2.0)
    before = link.telemetry()
    await fly_for(link, VelocityBodyFrd(FORWARD_M_S, 0.0, 0.0, 0.0), FORWARD_S)
    r["moved"] = (before, await fly_for(link, VelocityBodyFrd.zero(), 0.5))
    r["turned"] = (link.telemetry(), await fly_for(link, VelocityBodyFrd(0.0, 0.0, 0.0, YAW_RATE_RAD_S), YAW_S))
    await fly_for(link, VelocityBodyFrd.zero(), 0.3)
    await link.stop_offboard()
    r["hold_after_stop"] = await link.wait_for(mode_is(LinkFlightMode.HOLD), 2.0)
    gate.cut = True  # the first setpoint never arrives: the autopilot refuses offboard and says why
    await link.wait_for(lambda t: False, 0.7)  # older than the autopilot's freshness window (0.5 s)
    with pytest.raises(OffboardRejected) as rejected:
        await link.start_offboard()
    r["offboard_rejected"] = str(rejected.value)
    gate.cut = False

    await link.start_offboard()
    assert await link.wait_for(mode_is(LinkFlightMode.OFFBOARD), 2.0)
    gate.cut = True
    r["offboard_lost"] = await link.wait_for(lambda t: t.flight_mode != LinkFlightMode.OFFBOARD, 3.0)
    r["mode_after_loss"] = link.telemetry().flight_mode
    gate.cut = False

    await link.land()
    r["landed"] = await link.wait_for(lambda t: t.landed and not t.armed, 12.0)
    await link.close()
    return r


def run_sim() -> dict:
    world = new_world()
    gate = GatedPort(world.port)
    return asyncio.run(contract(SimLink(world, port=gate), gate))


def run_mavsdk() -> dict:
    world = new_world()
    gate = GatedPort(world.port)
    port = free_udp_port()
    cfg = MavlinkConfig(offboard_port=port, gcs_port=free_udp_port(), offboard_local_port=0, gcs_local_port=0)
    with MavlinkFace(gate, cfg) as face, RealtimeLoop(face, world_stepper(world)):
        return asyncio.run(asyncio.wait_for(contract(MavsdkLink(f"udpin://127.0.0.1:{port}"), gate), 40.0))


@pytest.mark.parametrize("run", [run_sim, run_mavsdk], ids=["sim", "mavsdk"])
def test_link_contract(run, caplog):
    with caplog.at_level(logging.INFO, logger="mavsdk"):
        r = run()
    complaints = [rec.getMessage() for rec in caplog.records if rec.name == "mavsdk" and rec.levelno >= logging.WARNING]
    assert not complaints, complaints  # no timeouts, no unanswered requests
    if run is run_mavsdk:
        assert any(rec.name == "mavsdk" for rec in caplog.records)  # MAVSDK's own log goes to logging
    assert r["connected"] == (True, False, True)
    assert r["reached_altitude"] and r["in_air"]
    # DISTANCE_SENSOR (PITCH_270) through the link: 0.3 m (the body's centre) on the ground, + the height in the air
    assert r["range_on_ground"] == pytest.approx(0.3, abs=0.05)
    # its cone's lowest ray (22.5 deg down) meets the ground 0.3 m below the sensor
    assert r["range_forward_on_ground"] == pytest.approx(0.3 / math.sin(math.radians(22.5)), abs=0.1)
    rng, alt = r["range_in_air"]
    assert rng == pytest.approx(alt + 0.3, abs=0.15), r["range_in_air"]
    assert "Return denied: no home position" in r["rtl_denied"]  # the autopilot's own reason
    assert r["offboard"]

    t0, t1 = r["moved"]
    heading = np.array([math.cos(t0.pose.yaw_rad), math.sin(t0.pose.yaw_rad)])
    d = t1.pose.position_m - t0.pose.position_m
    along, across = float(d[:2] @ heading), float(d[0] * -heading[1] + d[1] * heading[0])
    expected = FORWARD_M_S * FORWARD_S
    assert 0.6 * expected < along < 1.3 * expected, (along, d)
    assert abs(across) < 0.15 * expected and abs(d[2]) < 0.3, d

    y0, y1 = (t.pose.yaw_rad for t in r["turned"])
    turned = math.remainder(y1 - y0, 2 * math.pi)
    assert 0.6 * YAW_RATE_RAD_S * YAW_S < turned < 1.25 * YAW_RATE_RAD_S * YAW_S, math.degrees(turned)

    assert r["hold_after_stop"]
    assert "no recent offboard setpoints" in r["offboard_rejected"], r["offboard_rejected"]
    assert r["offboard_lost"] and r["mode_after_loss"] == LinkFlightMode.HOLD  # sim's default loss action
    assert r["landed"]


def test_sim_link_is_deterministic_in_sim_time():
    async def fly(link):
        await link.connect()
        await link.arm()
        await link.takeoff(altitude_m=TAKEOFF_ALT_M)
        ok = await link.wait_for(lambda t: t.altitude_m > 0.95 * TAKEOFF_ALT_M, 10.0)
        return ok, link.telemetry()

    a = asyncio.run(fly(SimLink(new_world())))
    b = asyncio.run(fly(SimLink(new_world())))
    assert a[0] and a == b
    assert a[1].stamp_s < 10.0  # simulated seconds, not wall seconds


def test_sim_link_wait_for_times_out_in_simulated_seconds():
    link = SimLink(new_world())
    t0 = link.now_s
    assert not asyncio.run(link.wait_for(lambda t: t.armed, 0.5))
    assert abs(link.now_s - t0 - 0.5) < 0.01


def test_mavsdk_link_reports_no_autopilot_clearly():
    link = MavsdkLink(f"udpin://127.0.0.1:{free_udp_port()}")
    with pytest.raises(LinkConnectError, match="no autopilot heard"):
        asyncio.run(link.connect(timeout_s=0.5))


def test_telemetry_cache_wakes_waiters_and_reports_a_silent_link():
    from app.links.telemetry import TelemetryCache

    async def scenario():
        cache = TelemetryCache(loss_s=0.3)
        assert not cache.get().link_alive and cache.get().flight_mode == LinkFlightMode.UNKNOWN
        waiter = asyncio.create_task(cache.wait_for(lambda t: t.armed, 2.0))
        await asyncio.sleep(0)  # let it start waiting
        cache.update(armed=True)
        woke = await asyncio.wait_for(waiter, 0.2)  # woken by the update, not by its timeout
        alive_now = cache.get().link_alive
        went_silent = await cache.wait_for(lambda t: not t.link_alive, 1.0)  # no update: the link dies
        return woke, alive_now, went_silent, await cache.wait_for(lambda t: False, 0.1)

    assert asyncio.run(scenario()) == (True, True, True, False)
