"""Which autopilot is on the link, and what its flight modes mean to the app (no I/O: unit-tested alone).

The mission tells apart a few modes (``LinkFlightMode``: OFFBOARD, HOLD, TAKEOFF, LAND, RETURN...).
PX4 has each as a mode of its own, and MAVSDK's ``flight_mode`` names them. ArduCopter has other
modes and flies two of the app's in one of them:

| the app's        | PX4                    | ArduCopter (HEARTBEAT custom_mode)                      |
| ---------------- | ---------------------- | ------------------------------------------------------- |
| OFFBOARD         | OFFBOARD               | GUIDED (4): MAVSDK's offboard plugin flies it there      |
| TAKEOFF          | AUTO.TAKEOFF           | GUIDED (4) while the link's own take-off climbs (below)  |
| HOLD             | AUTO.LOITER (Hold)     | BRAKE (17; MAVSDK's hold and offboard stop), LOITER (5)  |
| LAND             | AUTO.LAND              | LAND (9)                                                 |
| RETURN           | AUTO.RTL               | RTL (6), SMART_RTL (21), AUTO_RTL (27)                   |
| POSCTL           | POSCTL                 | POSHOLD (16)                                             |

Every other ArduCopter mode (STABILIZE, ALT_HOLD, AUTO, GUIDED_NOGPS...) is OTHER.

ArduCopter takes off in GUIDED (MAVSDK's ``takeoff`` switches there and sends the altitude in the
command) and stays in GUIDED hovering at the take-off altitude, where velocity setpoints then fly it
(one sent during the climb replaces the take-off). So GUIDED alone cannot say which it is:
:class:`GuidedRole` keeps what the link itself last did in GUIDED (armed or took off there: TAKEOFF;
sent a setpoint: OFFBOARD). GUIDED that the link did not enter (another client's) is OFFBOARD, as
MAVSDK names it.
"""

from __future__ import annotations

import enum

from app.links.telemetry import LinkFlightMode


class Autopilot(enum.Enum):
    """The flight stack on the link, from its HEARTBEAT's ``autopilot`` field (MAVSDK reads it)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    UNKNOWN = "unknown"

    @staticmethod
    def from_mavsdk(value) -> "Autopilot":
        """From ``mavsdk.asyncio.Autopilot`` (``System.autopilot_type()``: UNKNOWN 0, PX4 1, ARDUPILOT 2,
        GENERIC 3) or its name."""
        name = getattr(value, "name", value)
        if isinstance(name, int):
            name = {1: "PX4", 2: "ARDUPILOT"}.get(name, "UNKNOWN")
        return {"PX4": Autopilot.PX4, "ARDUPILOT": Autopilot.ARDUPILOT}.get(str(name).upper(), Autopilot.UNKNOWN)

    @staticmethod
    def from_heartbeat(mav_autopilot: int) -> "Autopilot":
        """From HEARTBEAT.autopilot (MAV_AUTOPILOT: 12 PX4, 3 ARDUPILOTMEGA)."""
        return {12: Autopilot.PX4, 3: Autopilot.ARDUPILOT}.get(int(mav_autopilot), Autopilot.UNKNOWN)


class CopterMode(enum.IntEnum):
    """ArduCopter's flight modes: HEARTBEAT.custom_mode (ArduCopter/mode.h ``Mode::Number``)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


_COPTER = {CopterMode.GUIDED: LinkFlightMode.OFFBOARD, CopterMode.BRAKE: LinkFlightMode.HOLD,
           CopterMode.LOITER: LinkFlightMode.HOLD, CopterMode.LAND: LinkFlightMode.LAND,
           CopterMode.RTL: LinkFlightMode.RETURN, CopterMode.SMART_RTL: LinkFlightMode.RETURN,
           CopterMode.AUTO_RTL: LinkFlightMode.RETURN, CopterMode.POSHOLD: LinkFlightMode.POSCTL}

# The modes ArduCopter arms in that the app flies from (LAND and BRAKE refuse: "BRAKE mode not armable").
ARDUPILOT_ARM_MODE = CopterMode.GUIDED


def copter_mode_name(custom_mode: int) -> str:
    try:
        return CopterMode(int(custom_mode)).name
    except ValueError:
        return f"MODE_{int(custom_mode)}"


def ardupilot_flight_mode(custom_mode: int, taking_off: bool = False) -> LinkFlightMode:
    """ArduCopter's HEARTBEAT custom_mode as the app's mode; GUIDED is TAKEOFF while ``taking_off``."""
    try:
        mode = CopterMode(int(custom_mode))
    except ValueError:
        return LinkFlightMode.OTHER
    if mode is CopterMode.GUIDED and taking_off:
        return LinkFlightMode.TAKEOFF
    return _COPTER.get(mode, LinkFlightMode.OTHER)


class GuidedRole:
    """What ArduCopter's GUIDED is flying for this link: its own take-off, or its setpoints.

    ``took_off()`` when the link switched to GUIDED to arm, or commanded the take-off; ``sent_setpoint()``
    when it sent a velocity setpoint (offboard); ``cancel()`` when that command failed. ``mode(custom_mode)``
    maps a heartbeat's mode. The take-off role waits for GUIDED to show (a heartbeat of the mode before the
    switch does not end it), then ends when the vehicle is in any other mode: a later GUIDED is someone
    else's (OFFBOARD) until the link acts again."""

    def __init__(self):
        self.pending = self.active = False

    @property
    def taking_off(self) -> bool:
        return self.pending or self.active

    def took_off(self) -> None:
        self.pending = True

    def sent_setpoint(self) -> None:
        self.pending = self.active = False

    cancel = sent_setpoint

    def mode(self, custom_mode: int) -> LinkFlightMode:
        if int(custom_mode) == CopterMode.GUIDED:
            self.active, self.pending = self.taking_off, False
        elif self.active:
            self.active = False
        return ardupilot_flight_mode(custom_mode, self.taking_off)
