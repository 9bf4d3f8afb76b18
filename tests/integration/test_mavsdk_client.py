"""End to end: the real MAVSDK 4.x asyncio client flies the simulated autopilot through the face.

Against both ports: ``SimVehicle`` (MuJoCo rigid body, PX4-like cascade and
autopilot) and the kinematic fake of ``tests/fake_autopilot.py``. The face and
the vehicle run in a background thread in real time; MAVSDK
connects on a port chosen free for this test (never PX4's 14540), arms, takes
off, starts offboard after a first setpoint, flies forward and then turns with
body-velocity setpoints, stops offboard, lands and sees the disarm.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time

import mavsdk
import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, OffboardResult, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync

from config.schema import MavlinkConfig
from sitl.mavlink.mavlink_face import MavlinkFace
from sitl.types import SetpointFrame
from sitl.physics.vehicle import standalone_vehicle

from fake_autopilot import FakeAutopilot, RealtimeLoop, RecordingPort, lockstep_stepper

FORWARD_M_S = 1.0
FORWARD_S = 3.0
YAW_RATE_DEG_S = 45.0
YAW_S = 2.0
TAKEOFF_ALT_M = 2.0
STREAM_PERIOD_S = 0.05  # the app's setpoint streamer runs at 20 Hz


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def first(gen, predicate, timeout_s: float):
    """The first item of a telemetry stream that satisfies ``predicate``."""
    async with asyncio.timeout(timeout_s):
        async for item in gen:
            if predicate(item):
                return item


async def stream_for(offboard: OffboardAsync, setpoint: VelocityBodyYawspeed, duration_s: float) -> None:
    """Send ``setpoint`` at 20 Hz for ``duration_s`` (what the app's streamer does)."""
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        await offboard.set_velocity_body(setpoint)
        await asyncio.sleep(STREAM_PERIOD_S)


async def pose(tel: TelemetryAsync) -> tuple[np.ndarray, float]:
    pv = await tel.position_velocity_ned()
    yaw_deg = (await tel.attitude_euler()).yaw_deg
    return np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m]), math.radians(yaw_deg)


async def latency_s(offboard: OffboardAsync, ap: RecordingPort, n: int = 10) -> list[float]:
    """Time from ``set_velocity_body`` to the port's ``offboard_setpoint`` with that value."""
    out = []
    for i in range(n):
        fwd = 0.01 * (i + 1)
        t0 = time.perf_counter()
        await offboard.set_velocity_body(VelocityBodyYawspeed(fwd, 0.0, 0.0, 0.0))
        async with asyncio.timeout(1.0):
            while True:
                with ap.lock:
                    hits = [t for t, sp in ap.setpoint_log if t >= t0 and sp.velocity_m_s
                            and abs(sp.velocity_m_s[0] - fwd) < 1e-6]
                if hits:
                    out.append(hits[0] - t0)
                    break
                await asyncio.sleep(0.0005)
    return out


async def fly(mavsdk_port: int, ap: RecordingPort) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    result: dict = {}
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the simulated autopilot"
        action, offboard, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok
                    and h.is_home_position_ok and h.is_local_position_ok, 10.0)
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        result["takeoff_alt_param_m"] = await action.get_takeoff_altitude()

        try:
            await offboard.start()
            result["offboard_without_setpoint"] = "started"
        except OffboardError as exc:
            result["offboard_without_setpoint"] = exc.result

        await action.arm()
        await first(tel.subscribe_armed(), bool, 3.0)
        await action.takeoff()
        await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 0.95 * TAKEOFF_ALT_M, 10.0)
        result["altitude_m"] = (await tel.position()).relative_altitude_m

        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        result["offboard_active"] = await offboard.is_active()
        result["latency_s"] = await latency_s(offboard, ap)

        p0, yaw0 = await pose(tel)
        await stream_for(offboard, VelocityBodyYawspeed(FORWARD_M_S, 0.0, 0.0, 0.0), FORWARD_S)
        await stream_for(offboard, VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0), 0.5)
        p1, yaw1 = await pose(tel)
        await stream_for(offboard, VelocityBodyYawspeed(0.0, 0.0, 0.0, YAW_RATE_DEG_S), YAW_S)
        await stream_for(offboard, VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0), 0.3)
        _, yaw2 = await pose(tel)
        result.update(p0=p0, p1=p1, yaw0=yaw0, yaw1=yaw1, yaw2=yaw2)

        await offboard.stop()
        result["mode_after_stop"] = await tel.flight_mode()
        await action.land()
        await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 15.0)
        await first(tel.subscribe_armed(), lambda armed: not armed, 5.0)
        result["disarmed"] = not await tel.armed()
    return result


_LOG_LEVELS = {mavsdk.LogLevel.DEBUG: logging.DEBUG, mavsdk.LogLevel.INFO: logging.INFO,
               mavsdk.LogLevel.WARN: logging.WARNING, mavsdk.LogLevel.ERROR: logging.ERROR}


@pytest.fixture
def mavsdk_log():
    """MAVSDK's own log, into ``logging`` (not coloured stderr) and kept for assertions."""
    records: list[tuple[mavsdk.LogLevel, str]] = []
    logger = logging.getLogger("mavsdk")

    def on_log(level, message, file, line) -> bool:
        records.append((level, message))
        logger.log(_LOG_LEVELS.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
        return True  # handled: no default printing

    mavsdk.log_subscribe(on_log)
    yield records
    mavsdk.log_unsubscribe()


def make_port(kind: str):
    """(port, step) for the realtime loop."""
    if kind == "fake":
        fake = FakeAutopilot()
        return fake, fake.step
    vehicle = standalone_vehicle(seed=0)
    return vehicle, lockstep_stepper(vehicle)


@pytest.mark.parametrize("kind", ["sim", "fake"])
def test_mavsdk_arms_takes_off_flies_body_velocity_and_lands(kind, mavsdk_log):
    mavsdk_port = free_udp_port()
    cfg = MavlinkConfig(offboard_port=mavsdk_port, gcs_port=free_udp_port(), offboard_local_port=0,
                        gcs_local_port=0)
    port, step = make_port(kind)
    ap = RecordingPort(port)
    with MavlinkFace(ap, cfg) as face, RealtimeLoop(face, step):
        r = asyncio.run(asyncio.wait_for(fly(mavsdk_port, ap), timeout=45.0))
    print(f"{kind}: forward {r['p1'] - r['p0']}, yaw {math.degrees(r['yaw1']):.1f} -> "
          f"{math.degrees(r['yaw2']):.1f} deg, takeoff to {r['altitude_m']:.2f} m")

    assert abs(r["takeoff_alt_param_m"] - TAKEOFF_ALT_M) < 1e-6
    assert ap.get_param("MIS_TAKEOFF_ALT") == TAKEOFF_ALT_M  # PARAM_SET reached the vehicle
    assert r["offboard_without_setpoint"] == OffboardResult.NO_SETPOINT_SET  # MAVSDK checks it itself
    assert abs(r["altitude_m"] - TAKEOFF_ALT_M) < 0.3
    assert r["offboard_active"]

    d = r["p1"] - r["p0"]
    heading = np.array([math.cos(r["yaw0"]), math.sin(r["yaw0"])])
    along = float(d[:2] @ heading)
    across = float(d[0] * -heading[1] + d[1] * heading[0])
    expected = FORWARD_M_S * FORWARD_S
    assert 0.6 * expected < along < 1.25 * expected, (along, expected)
    assert abs(across) < 0.15 * expected
    assert abs(d[2]) < 0.3

    turned_deg = math.degrees(math.remainder(r["yaw2"] - r["yaw1"], 2 * math.pi))
    assert 0.6 * YAW_RATE_DEG_S * YAW_S < turned_deg < 1.25 * YAW_RATE_DEG_S * YAW_S, turned_deg

    body = [sp for _, sp in ap.setpoint_log if sp.frame == SetpointFrame.BODY_NED]
    assert body and all(sp.yaw_rate_rad_s is not None and sp.yaw_rad is None for sp in body)
    assert max(sp.yaw_rate_rad_s for sp in body) == np.float32(math.radians(YAW_RATE_DEG_S))

    lat = sorted(r["latency_s"])
    print(f"{kind}: set_velocity_body -> offboard_setpoint latency: median {1e3 * lat[len(lat) // 2]:.2f} ms, "
          f"max {1e3 * lat[-1]:.2f} ms over {len(lat)}")
    assert lat[len(lat) // 2] < 0.05
    assert r["disarmed"]
    complaints = [m for level, m in mavsdk_log if level >= mavsdk.LogLevel.WARN]
    assert not complaints, complaints  # no timeouts, no unsupported or unanswered requests
