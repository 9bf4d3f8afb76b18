"""The seam between the app and any drone: ``VehicleLink``, its errors, and its implementations.

- ``MavsdkLink`` (``app/links/link_mavsdk.py``): MAVSDK 4.x asyncio, for a real PX4,
  PX4 SITL and our simulator's MAVLink face (``sitl.mavlink.mavlink_face``).
- ``SimLink`` (``app/links/link_sim.py``): in-process lockstep on a ``sitl.physics.world.SimWorld``;
  time moves only in ``advance`` / ``wait_for`` (simulation seconds, no wall clock).

Both follow one contract (``tests/integration/test_links.py``): commands answer when the
autopilot acknowledged them, a refusal raises a ``LinkError`` subclass naming
the autopilot's reason; ``telemetry()`` is the latest cached snapshot and
``wait_for`` waits on telemetry updates in the link's own clock. Like MAVSDK,
a link re-sends the last velocity setpoint by itself (about 20 Hz) until
``stop_offboard``: a stalled caller keeps the last command flying, so the
app's setpoint streamer needs its own staleness watchdog (docs/design.md).
"""

from __future__ import annotations

from typing import Protocol

from control.types import VelocityBodyFrd

from app.links.telemetry import LinkFlightMode, Predicate, VehicleTelemetry

__all__ = ["VehicleLink", "LinkError", "LinkConnectError", "LinkTimeout", "CommandDenied", "OffboardRejected",
           "LinkFlightMode", "VehicleTelemetry", "MavsdkLink", "SimLink"]

# How often a link re-sends the last setpoint by itself (MAVSDK's offboard plugin: ~20 Hz).
SETPOINT_RESEND_HZ = 20.0


class LinkError(RuntimeError):
    """A vehicle link failed; the message says what was asked and why it failed."""


class LinkConnectError(LinkError):
    """No connection (bad URL, port taken) or no autopilot answered in time."""


class LinkTimeout(LinkError):
    """A command got no answer in time (it may still take effect: MAVLink commands can)."""


class CommandDenied(LinkError):
    """The autopilot refused a command (arm, takeoff, land, mode change...)."""

    def __init__(self, command: str, result: str, reason: str = ""):
        self.command, self.result, self.reason = command, result, reason
        super().__init__(f"{command}: {result}" + (f" ({reason})" if reason else ""))


class OffboardRejected(CommandDenied):
    """The autopilot refused offboard mode (e.g. no recent setpoints, not armed)."""


class VehicleLink(Protocol):
    """What the mission runner needs from a drone. Units in names; yaw rate in rad/s here."""

    async def connect(self, timeout_s: float = 10.0) -> None: ...

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float | None = None) -> None: ...

    async def start_offboard(self) -> None:
        """Send a zero velocity setpoint, then switch to offboard (MAVSDK and PX4 require a setpoint first)."""

    async def stop_offboard(self) -> None:
        """Leave offboard (PX4: to Hold) and stop re-sending setpoints."""

    async def send_velocity_body(self, cmd: VelocityBodyFrd) -> None: ...

    async def hold(self) -> None: ...

    async def land(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    async def disarm(self) -> None: ...

    def telemetry(self) -> VehicleTelemetry: ...

    async def wait_for(self, predicate: Predicate, timeout_s: float) -> bool:
        """True once ``predicate(telemetry)`` holds, False after ``timeout_s`` of the link's clock."""

    async def close(self) -> None: ...


def __getattr__(name):  # the implementations import heavy packages (mavsdk, mujoco): load on use
    if name == "MavsdkLink":
        from app.links.link_mavsdk import MavsdkLink

        return MavsdkLink
    if name == "SimLink":
        from app.links.link_sim import SimLink

        return SimLink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
