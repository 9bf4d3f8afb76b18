"""``MavsdkLink``: the ``VehicleLink`` over MAVSDK 4.x (asyncio API, native binding).

Works against a real PX4, PX4 SITL and our simulator's MAVLink face. Facts it
relies on are in ``shared/notes/mavsdk-v4.md``: ``first_autopilot`` returns None
on timeout; ``offboard.start()`` needs a setpoint first; MAVSDK re-sends the
last setpoint at ~20 Hz by itself; yaw rate is deg/s in
``VelocityBodyYawspeed`` (converted here, and only here); PX4 explains a refused
command in a STATUSTEXT, which the errors raised here quote.

Telemetry streams (position_velocity_ned, attitude_euler, armed, in_air,
landed_state, flight_mode, battery, status_text, distance_sensor) run as background tasks that
fill a :class:`app.telemetry.TelemetryCache`; ``close()`` cancels them.
MAVSDK's own log goes to ``logging`` (logger ``mavsdk``), not coloured stderr.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync

from control.types import PoseNed, VelocityBodyFrd

from .links import CommandDenied, LinkConnectError, LinkError, LinkTimeout, OffboardRejected
from .telemetry import LinkFlightMode, Predicate, TelemetryCache, VehicleTelemetry

log = logging.getLogger(__name__)

DEFAULT_URL = "udpin://0.0.0.0:14540"  # PX4 SITL sends its offboard link to 127.0.0.1:14540
# After a refusal, wait this long for the autopilot's STATUSTEXT explaining it.
REASON_WAIT_S = 0.3
_STATUS_KEEP = 32

_LOG_LEVELS = {mavsdk.LogLevel.DEBUG: logging.DEBUG, mavsdk.LogLevel.INFO: logging.INFO,
               mavsdk.LogLevel.WARN: logging.WARNING, mavsdk.LogLevel.ERROR: logging.ERROR}
_log_users = 0


def _on_mavsdk_log(level, message, file, line) -> bool:
    logging.getLogger("mavsdk").log(_LOG_LEVELS.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
    return True  # handled: MAVSDK prints nothing itself


def _route_mavsdk_log(on: bool) -> None:
    """MAVSDK's log subscription is process-wide: keep it while any link is open."""
    global _log_users
    _log_users += 1 if on else -1
    if on and _log_users == 1:
        mavsdk.log_subscribe(_on_mavsdk_log)
    elif not on and _log_users == 0:
        mavsdk.log_unsubscribe()


class MavsdkLink:
    """A ``VehicleLink`` to one autopilot at ``url`` (``udpin://IP:PORT``, ``udpout://``, ``serial://``...)."""

    def __init__(self, url: str = DEFAULT_URL, component: ComponentType = ComponentType.GROUND_STATION,
                 require_armable: bool = True):
        self.url = url
        self.component = component
        self.require_armable = require_armable
        self.cache = TelemetryCache()
        self.status_texts: collections.deque[tuple[float, str]] = collections.deque(maxlen=_STATUS_KEEP)
        self._mavsdk: Mavsdk | None = None
        self._tasks: list[asyncio.Task] = []
        self._status_arrived = asyncio.Event()
        self.action = self.offboard = self.tel = None

    # --- connection ----------------------------------------------------------------------

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Discover the autopilot, start the telemetry tasks, wait for a position (and armable health)."""
        end = time.monotonic() + timeout_s
        _route_mavsdk_log(True)
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(self.component))
        await self._mavsdk.__aenter__()
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as exc:
            await self.close()
            raise LinkConnectError(f"MAVSDK cannot open {self.url!r}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=max(0.1, end - time.monotonic()))
        if system is None:
            await self.close()
            raise LinkConnectError(f"no autopilot heard on {self.url} within {timeout_s:g} s")
        self.action, self.offboard, self.tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        self._start_streams()
        ok = await self.cache.wait_for(lambda t: t.has_position and t.flight_mode != LinkFlightMode.UNKNOWN,
                                       max(0.1, end - time.monotonic()))
        if ok and self.require_armable:
            ok = await self._wait_armable(max(0.1, end - time.monotonic()))
        if not ok:
            await self.close()
            raise LinkConnectError(f"autopilot on {self.url} sent no position/mode"
                                   f"{' or never became armable' if self.require_armable else ''} "
                                   f"within {timeout_s:g} s")

    async def _wait_armable(self, timeout_s: float) -> bool:
        try:
            async with asyncio.timeout(timeout_s), contextlib.aclosing(self.tel.subscribe_health()) as health:
                async for h in health:
                    if h.is_armable and h.is_local_position_ok and h.is_home_position_ok:
                        return True
        except TimeoutError:
            return False
        return False

    def _start_streams(self) -> None:
        tel, c = self.tel, self.cache
        streams = {
            "position_velocity_ned": (tel.subscribe_position_velocity_ned, self._on_position_velocity),
            "attitude_euler": (tel.subscribe_attitude_euler, self._on_attitude),
            "armed": (tel.subscribe_armed, lambda a: c.update(armed=bool(a))),
            "in_air": (tel.subscribe_in_air, lambda a: c.update(in_air=bool(a))),
            "landed_state": (tel.subscribe_landed_state, lambda s: c.update(landed=s == LandedState.ON_GROUND)),
            "flight_mode": (tel.subscribe_flight_mode,
                            lambda m: c.update(flight_mode=LinkFlightMode.from_name(m.name))),
            "battery": (tel.subscribe_battery, lambda b: c.update(battery_pct=float(b.remaining_percent))),
            "status_text": (tel.subscribe_status_text, self._on_status_text),
            "distance_sensor": (tel.subscribe_distance_sensor, self._on_distance),
        }
        for name, (subscribe, handle) in streams.items():
            self._tasks.append(asyncio.create_task(_consume(subscribe(), handle), name=f"mavsdk-{name}"))

    def _on_position_velocity(self, pv) -> None:
        p, v = pv.position, pv.velocity
        yaw = self.cache.get().pose.yaw_rad
        self.cache.update(stamp_s=time.monotonic(), pose=PoseNed(p.north_m, p.east_m, p.down_m, yaw),
                          velocity_ned_m_s=(v.north_m_s, v.east_m_s, v.down_m_s))

    def _on_attitude(self, e) -> None:
        pose = self.cache.get().pose
        self.cache.update(pose=PoseNed(pose.north_m, pose.east_m, pose.down_m, math.radians(e.yaw_deg)))

    def _on_distance(self, ds) -> None:
        """A rangefinder's reading: downward (MAVSDK gives PITCH_270 as pitch -90 deg) or forward (ROTATION_NONE:
        roll, pitch and yaw 0); other orientations are ignored."""
        o = ds.orientation
        down = _near_deg(o.pitch_deg, -90.0)
        forward = _near_deg(o.roll_deg, 0.0) and _near_deg(o.pitch_deg, 0.0) and _near_deg(o.yaw_deg, 0.0)
        if not (down or forward):
            return
        d, lo, hi = ds.current_distance_m, ds.minimum_distance_m, ds.maximum_distance_m
        ok = math.isfinite(d) and not (math.isfinite(lo) and d < lo) and not (math.isfinite(hi) and d > hi)
        value, now = float(d) if ok else math.nan, time.monotonic()
        if down:
            self.cache.update(range_down_m=value, range_stamp_s=now)
        else:
            self.cache.update(range_forward_m=value, range_forward_stamp_s=now)

    def _on_status_text(self, st) -> None:
        self.status_texts.append((time.monotonic(), st.text))
        arrived, self._status_arrived = self._status_arrived, asyncio.Event()
        arrived.set()
        log.info("autopilot: %s", st.text)

    async def close(self) -> None:
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            await m.__aexit__(None, None, None)
            _route_mavsdk_log(False)

    # --- commands ------------------------------------------------------------------------

    async def arm(self) -> None:
        await self._command("arm", self._need().arm)

    async def takeoff(self, altitude_m: float | None = None) -> None:
        if altitude_m is not None:
            await self._command("set takeoff altitude", self._need().set_takeoff_altitude, float(altitude_m))
        await self._command("takeoff", self.action.takeoff)

    async def start_offboard(self) -> None:
        self._need()
        await self.send_velocity_body(VelocityBodyFrd.zero())
        await self._command("start offboard", self.offboard.start)

    async def stop_offboard(self) -> None:
        self._need()
        await self._command("stop offboard", self.offboard.stop)

    async def send_velocity_body(self, cmd: VelocityBodyFrd) -> None:
        self._need()
        sp = VelocityBodyYawspeed(float(cmd.forward_m_s), float(cmd.right_m_s), float(cmd.down_m_s),
                                  math.degrees(cmd.yaw_rate_rad_s))  # MAVSDK wants deg/s
        await self._command("set velocity", self.offboard.set_velocity_body, sp)

    async def hold(self) -> None:
        await self._command("hold", self._need().hold)

    async def land(self) -> None:
        await self._command("land", self._need().land)

    async def return_to_launch(self) -> None:
        await self._command("return to launch", self._need().return_to_launch)

    async def disarm(self) -> None:
        await self._command("disarm", self._need().disarm)

    def telemetry(self) -> VehicleTelemetry:
        return self.cache.get()

    async def wait_for(self, predicate: Predicate, timeout_s: float) -> bool:
        return await self.cache.wait_for(predicate, timeout_s)

    # --- helpers -------------------------------------------------------------------------

    def _need(self) -> ActionAsync:
        if self.action is None:
            raise LinkError(f"MavsdkLink({self.url!r}): not connected (call connect() first)")
        return self.action

    async def _command(self, name: str, call, *args) -> None:
        """Run one MAVSDK call; a refusal becomes a ``LinkError`` quoting the autopilot's STATUSTEXT."""
        t0 = time.monotonic()
        try:
            await call(*args)
        except (ActionError, OffboardError) as exc:
            result = exc.result.name
            error = OffboardRejected if isinstance(exc, OffboardError) else CommandDenied
            if result == "TIMEOUT":
                raise LinkTimeout(f"{name}: no answer from the autopilot on {self.url} "
                                  "(the command may still take effect)") from exc
            raise error(name, result, await self._reason_since(t0)) from exc

    async def _reason_since(self, t0: float) -> str:
        """The autopilot's STATUSTEXTs since ``t0`` (waiting briefly: they can follow the ack)."""
        end = time.monotonic() + REASON_WAIT_S
        while True:
            texts = [text for t, text in self.status_texts if t >= t0]
            left = end - time.monotonic()
            if texts or left <= 0:
                return "; ".join(texts)
            try:
                await asyncio.wait_for(self._status_arrived.wait(), left)
            except TimeoutError:
                pass


def _near_deg(angle_deg: float, target_deg: float, tol_deg: float = 1.0) -> bool:
    return math.isfinite(angle_deg) and abs((angle_deg - target_deg + 180.0) % 360.0 - 180.0) <= tol_deg


async def _consume(gen, handle) -> None:
    """Feed every item of a MAVSDK stream to ``handle`` until cancelled (the generator cleans up)."""
    try:
        async for item in gen:
            handle(item)
    finally:
        await gen.aclose()
