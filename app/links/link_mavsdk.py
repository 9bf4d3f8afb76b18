"""``MavsdkLink``: the ``VehicleLink`` over MAVSDK 4.x (asyncio API, native binding).

Works against a real PX4, PX4 SITL, ArduCopter (SITL too) and our simulator's MAVLink
face. Facts it relies on are in ``shared/notes/mavsdk-v4.md``: ``first_autopilot`` returns None
on timeout; ``offboard.start()`` needs a setpoint first; MAVSDK re-sends the
last setpoint at ~20 Hz by itself; yaw rate is deg/s in
``VelocityBodyYawspeed`` (converted here, and only here); PX4 explains a refused
command in a STATUSTEXT, which the errors raised here quote.

Telemetry streams (position_velocity_ned, attitude_euler, armed, in_air,
landed_state, flight_mode, battery, status_text, distance_sensor) run as background tasks that
fill a :class:`app.links.telemetry.TelemetryCache`; ``close()`` cancels them.
MAVSDK's own log goes to ``logging`` (logger ``mavsdk``), not coloured stderr.

The autopilot is recognised from its HEARTBEAT (MAVSDK's ``System.autopilot_type()``) and kept in
``link.autopilot`` (``Autopilot.PX4`` / ``ARDUPILOT`` / ``UNKNOWN``; its value "px4", "ardupilot",
"unknown"). On ArduPilot (app/links/autopilot_modes.py) the flight mode comes from the HEARTBEAT's
custom_mode, not MAVSDK's PX4-shaped ``flight_mode`` (GUIDED is OFFBOARD, or TAKEOFF during the
link's own take-off; BRAKE and LOITER are HOLD; LAND; RTL is RETURN); ``arm`` switches to GUIDED
first (ArduCopter refuses to arm in LAND or BRAKE, where a landing leaves it); the take-off altitude
travels in the take-off command (``set_takeoff_altitude`` is MAVSDK's, no parameter); and the link
asks for the streams the app needs with SET_MESSAGE_INTERVAL (``ARDUPILOT_RATES_HZ``): ArduCopter
streams only what its MAVn_* / SRn_* parameters say, by default nothing but HEARTBEAT.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import time

import mavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkDirectError, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync

from control.types import PoseNed, VelocityBodyFrd

from app.links.autopilot_modes import ARDUPILOT_ARM_MODE, Autopilot, CopterMode, GuidedRole, copter_mode_name
from app.links.links import CommandDenied, LinkConnectError, LinkError, LinkTimeout, OffboardRejected
from app.links.telemetry import LinkFlightMode, Predicate, TelemetryCache, VehicleTelemetry

log = logging.getLogger(__name__)

DEFAULT_URL = "udpin://0.0.0.0:14540"  # PX4 SITL sends its offboard link to 127.0.0.1:14540
# After a refusal, wait this long for the autopilot's STATUSTEXT explaining it.
REASON_WAIT_S = 0.3
_STATUS_KEEP = 32
# What the app reads, and how often ArduPilot is asked to send it (SET_MESSAGE_INTERVAL on this link):
# message id -> Hz. The tick runs at 20 Hz and pairs frames with odometry (position, attitude); the
# altitude floor reads the downward rangefinder; MAVSDK's health needs SYS_STATUS (pre-arm), GPS and
# GLOBAL_POSITION_INT; the battery comes from SYS_STATUS / BATTERY_STATUS; home from HOME_POSITION.
ARDUPILOT_RATES_HZ = {
    32: 30.0,   # LOCAL_POSITION_NED: position and velocity (MAVSDK position_velocity_ned)
    30: 30.0,   # ATTITUDE: heading (attitude_euler)
    132: 20.0,  # DISTANCE_SENSOR: rangefinders (distance_sensor)
    1: 2.0,     # SYS_STATUS: pre-arm health, battery
    147: 2.0,   # BATTERY_STATUS: remaining percent
    33: 5.0,    # GLOBAL_POSITION_INT
    24: 2.0,    # GPS_RAW_INT: fix (health's global position)
    242: 0.5,   # HOME_POSITION
}
MAV_CMD_DO_SET_MODE, MAV_CMD_SET_MESSAGE_INTERVAL = 176, 511
MODE_SWITCH_WAIT_S = 5.0  # ArduPilot shows a new mode in its next heartbeat (1 Hz)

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
        self.direct: MavlinkDirectAsync | None = None
        self.autopilot = Autopilot.UNKNOWN
        self.system_id = 1
        self.custom_mode: int | None = None  # the raw HEARTBEAT custom_mode (ArduPilot only)
        self.guided = GuidedRole()
        self.rate_errors: list[str] = []  # stream requests the autopilot refused (ArduPilot)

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
        self.autopilot = Autopilot.from_mavsdk(await system.autopilot_type())
        self.system_id = int(await system.get_system_id())
        log.info("autopilot on %s: %s (system %d)", self.url, self.autopilot.value, self.system_id)
        if self.autopilot is Autopilot.ARDUPILOT:
            self.direct = MavlinkDirectAsync(system)
        self._start_streams()
        if self.autopilot is Autopilot.ARDUPILOT:
            await self._request_rates(ARDUPILOT_RATES_HZ)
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
        if self.direct is not None:  # ArduPilot: the mode from its heartbeat (app/links/autopilot_modes.py)
            streams["flight_mode"] = (lambda: self.direct.subscribe_message("HEARTBEAT"), self._on_heartbeat)
        for name, (subscribe, handle) in streams.items():
            self._tasks.append(asyncio.create_task(_consume(subscribe(), handle), name=f"mavsdk-{name}"))

    def _on_heartbeat(self, msg) -> None:
        """ArduPilot's HEARTBEAT (its autopilot component's): custom_mode -> the app's flight mode."""
        if msg.system_id != self.system_id or msg.component_id != 1:
            return
        try:
            fields = json.loads(msg.fields_json)
            custom_mode = int(fields["custom_mode"])
        except (ValueError, KeyError, TypeError):
            return
        if custom_mode != self.custom_mode:
            log.info("ArduPilot mode %s", copter_mode_name(custom_mode))
        self.custom_mode = custom_mode
        self.cache.update(flight_mode=self.guided.mode(custom_mode))

    @property
    def autopilot_mode(self) -> str:
        """The autopilot's own name of its mode (ArduPilot: ``GUIDED``, ``BRAKE``...), else the app's."""
        if self.autopilot is Autopilot.ARDUPILOT and self.custom_mode is not None:
            return copter_mode_name(self.custom_mode)
        return self.telemetry().flight_mode.value

    async def _request_rates(self, rates_hz: dict[int, float]) -> None:
        """SET_MESSAGE_INTERVAL for each message on this link; a refusal is logged and kept in
        ``rate_errors`` (an autopilot without a rangefinder may still accept its interval)."""
        for msg_id, hz in rates_hz.items():
            why = await self._direct_command(MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
            if why:
                self.rate_errors.append(f"message {msg_id} at {hz:g} Hz: {why}")
                log.warning("autopilot on %s: stream request %s", self.url, self.rate_errors[-1])

    async def _direct_command(self, command: int, *params: float) -> str:
        """One COMMAND_LONG through MAVSDK's mavlink_direct; "" when accepted, else why not."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields = {"target_system": self.system_id, "target_component": 1, "command": int(command),
                  "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        try:
            ack = await self.direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, self.system_id, 1,
                                                                json.dumps(fields)))
        except MavlinkDirectError as exc:
            return f"no answer ({exc})"
        try:
            result = int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, TypeError):
            return f"unreadable ack {ack.fields_json!r}"
        return "" if result == 0 else f"MAV_RESULT {result}"

    async def _set_copter_mode(self, mode: CopterMode) -> None:
        """DO_SET_MODE to an ArduCopter mode, then wait for its heartbeat to show it."""
        why = await self._direct_command(MAV_CMD_DO_SET_MODE, 1.0, float(mode))
        if why:
            raise CommandDenied(f"set mode {mode.name}", why, await self._reason_since(time.monotonic() - REASON_WAIT_S))
        if not await self.cache.wait_for(lambda t: self.custom_mode == mode, MODE_SWITCH_WAIT_S):
            raise LinkTimeout(f"set mode {mode.name}: the heartbeat still shows "
                              f"{copter_mode_name(self.custom_mode or 0)} after {MODE_SWITCH_WAIT_S:g} s")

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
        self.direct = None
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            await m.__aexit__(None, None, None)
            _route_mavsdk_log(False)

    # --- commands ------------------------------------------------------------------------

    async def arm(self) -> None:
        """Arm. ArduPilot: in GUIDED, where MAVSDK's take-off and offboard fly it (it refuses to arm in
        LAND or BRAKE); the link then reports GUIDED as TAKEOFF until it sends a setpoint."""
        self._need()
        if self.autopilot is Autopilot.ARDUPILOT:
            self.guided.took_off()
            try:
                if self.custom_mode != ARDUPILOT_ARM_MODE:
                    await self._set_copter_mode(ARDUPILOT_ARM_MODE)
                await self._command("arm", self.action.arm)
            except LinkError:
                self.guided.cancel()
                raise
            return
        await self._command("arm", self.action.arm)

    async def takeoff(self, altitude_m: float | None = None) -> None:
        """Take off to ``altitude_m`` above home (None: the autopilot's own). PX4 takes it from its
        MIS_TAKEOFF_ALT parameter (which MAVSDK's ``set_takeoff_altitude`` sets); ArduPilot from the
        take-off command, in GUIDED (MAVSDK keeps the altitude and sends it there)."""
        self._need()
        if altitude_m is not None:
            await self._command("set takeoff altitude", self.action.set_takeoff_altitude, float(altitude_m))
        if self.autopilot is Autopilot.ARDUPILOT:
            self.guided.took_off()
            try:
                await self._command("takeoff", self.action.takeoff)
            except LinkError:
                self.guided.cancel()
                raise
            return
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
        self.guided.sent_setpoint()  # ArduPilot: GUIDED now flies the setpoints (OFFBOARD), not a take-off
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
