"""``SimLink``: the in-process, lockstep ``VehicleLink`` on a ``sitl.physics.world.SimWorld``.

Commands go straight to the world's ``AutopilotPort`` (the same object the
MAVLink face serves), stamped with simulation time. Nothing here reads the wall
clock: time moves only when the owner calls :meth:`SimLink.advance` or
``await link.wait_for(...)``, which steps the world until the predicate holds
or the simulated timeout passed, so a lockstep run is deterministic.

Like MAVSDK's offboard plugin, the link re-sends the last setpoint at
``SETPOINT_RESEND_HZ`` until ``stop_offboard``; the mission behaves the same
over both links (a stale command keeps flying unless the app's watchdog acts).
"""

from __future__ import annotations

import math

from control.geometry import quat_to_R, yaw_of
from control.types import PoseNed, VelocityBodyFrd
from sitl.types import AutopilotPort, CommandReply, FlightMode, LandedState, OffboardSetpoint, SetpointFrame

from app.links.links import SETPOINT_RESEND_HZ, CommandDenied, LinkConnectError, OffboardRejected
from app.links.telemetry import LinkFlightMode, Predicate, VehicleTelemetry

_MODES = {FlightMode.OFFBOARD: LinkFlightMode.OFFBOARD, FlightMode.HOLD: LinkFlightMode.HOLD,
          FlightMode.TAKEOFF: LinkFlightMode.TAKEOFF, FlightMode.LAND: LinkFlightMode.LAND,
          FlightMode.RETURN: LinkFlightMode.RETURN, FlightMode.POSCTL: LinkFlightMode.POSCTL}


def setpoint_of(cmd: VelocityBodyFrd) -> OffboardSetpoint:
    """A body-frame velocity + yaw-rate setpoint, as MAVSDK's ``set_velocity_body`` sends it (type_mask 1479)."""
    return OffboardSetpoint(SetpointFrame.BODY_NED, velocity_m_s=(cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s),
                            yaw_rate_rad_s=cmd.yaw_rate_rad_s)


def vehicle_telemetry(t, link_alive: bool = True) -> VehicleTelemetry:
    """The simulated autopilot's telemetry (``sitl.types``) as a link reports it (odometry, not truth);
    both rangefinders are read at the telemetry's time."""
    yaw = yaw_of(quat_to_R(t.attitude_quat_wxyz))
    n, e, d = (float(x) for x in t.position_m)
    vel = tuple(float(x) for x in t.velocity_m_s)
    in_air = t.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)
    return VehicleTelemetry(stamp_s=float(t.time_s), pose=PoseNed(n, e, d, float(yaw)), velocity_ned_m_s=vel,
                            armed=bool(t.armed), in_air=in_air, landed=t.landed_state == LandedState.ON_GROUND,
                            flight_mode=_MODES.get(t.mode, LinkFlightMode.OTHER),
                            battery_pct=float(t.battery_remaining_pct), link_alive=link_alive,
                            range_down_m=float(t.range_down_m), range_stamp_s=float(t.time_s),
                            range_forward_m=float(t.range_forward_m), range_forward_stamp_s=float(t.time_s))


class SimLink:
    """A ``VehicleLink`` in lockstep with ``world``; ``port`` defaults to ``world.port``.

    ``port`` may wrap ``world.port`` (tests inject faults that way, e.g. setpoints
    that never arrive). ``resend_hz`` 0 turns the MAVSDK-like re-sending off.
    """

    def __init__(self, world, port: AutopilotPort | None = None, resend_hz: float = SETPOINT_RESEND_HZ):
        self.world = world
        self.port = world.port if port is None else port
        self.resend_period_s = 1.0 / resend_hz if resend_hz > 0 else math.inf
        self._setpoint: OffboardSetpoint | None = None
        self._next_resend_s = math.inf
        self._connected = False

    @property
    def now_s(self) -> float:
        return self.world.time_s

    # --- time ----------------------------------------------------------------------------

    def advance(self, dt_s: float) -> None:
        """Step the world by ``dt_s`` simulated seconds (whole control periods)."""
        end = self.world.time_s + dt_s
        while self.world.time_s + 1e-9 < end:
            self._step()

    def step(self) -> None:
        """One control period of the world (re-sending the last setpoint when it is due)."""
        self._step()

    def _step(self) -> None:
        if self._setpoint is not None and self.world.time_s + 1e-9 >= self._next_resend_s:
            self.port.offboard_setpoint(self.world.time_s, self._setpoint)
            self._next_resend_s = self.world.time_s + self.resend_period_s
        self.world.step()

    async def wait_for(self, predicate: Predicate, timeout_s: float) -> bool:
        """Step the world until ``predicate(telemetry)`` holds (True) or ``timeout_s`` simulated seconds pass."""
        end = self.world.time_s + timeout_s
        while not predicate(self.telemetry()):
            if self.world.time_s + 1e-9 >= end:
                return False
            self._step()
        return True

    # --- commands ------------------------------------------------------------------------

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Nothing to discover in process; fails if the port gives no telemetry."""
        try:
            self.port.telemetry()
        except Exception as exc:  # a broken port is a broken link
            raise LinkConnectError(f"SimLink: the simulated autopilot gives no telemetry: {exc}") from exc
        self._connected = True

    async def arm(self) -> None:
        _check("arm", self.port.arm(self.now_s))

    async def takeoff(self, altitude_m: float | None = None) -> None:
        _check("takeoff", self.port.takeoff(self.now_s, altitude_m))

    async def start_offboard(self) -> None:
        await self.send_velocity_body(VelocityBodyFrd.zero())
        _check("start offboard", self.port.set_mode(self.now_s, FlightMode.OFFBOARD), OffboardRejected)

    async def stop_offboard(self) -> None:
        self._setpoint, self._next_resend_s = None, math.inf
        _check("stop offboard", self.port.set_mode(self.now_s, FlightMode.HOLD), OffboardRejected)

    async def send_velocity_body(self, cmd: VelocityBodyFrd) -> None:
        self._setpoint = setpoint_of(cmd)
        self.port.offboard_setpoint(self.now_s, self._setpoint)
        self._next_resend_s = self.now_s + self.resend_period_s

    async def hold(self) -> None:
        _check("hold", self.port.set_mode(self.now_s, FlightMode.HOLD))

    async def land(self) -> None:
        _check("land", self.port.land(self.now_s))

    async def return_to_launch(self) -> None:
        _check("return to launch", self.port.return_to_launch(self.now_s))

    async def disarm(self) -> None:
        _check("disarm", self.port.disarm(self.now_s))

    def telemetry(self) -> VehicleTelemetry:
        return vehicle_telemetry(self.port.telemetry(), link_alive=self._connected)

    async def close(self) -> None:
        self._setpoint, self._next_resend_s = None, math.inf
        self._connected = False


def _check(command: str, reply: CommandReply, error=CommandDenied) -> None:
    if not reply.ok:
        raise error(command, reply.result.name, reply.reason)
