"""Which autopilot a link talks to, and ArduCopter's modes as the app's (app/links/autopilot_modes.py), without SITL.

The mission relies on OFFBOARD (offboard_active), HOLD, LAND, RETURN and TAKEOFF; on ArduPilot they come
from HEARTBEAT.custom_mode, where GUIDED is both MAVSDK's offboard and the take-off (tests/e2e/test_ardupilot_sitl.py
flies the real one).
"""

from __future__ import annotations

import pytest
from mavsdk.asyncio import Autopilot as MavsdkAutopilot

from app.links.autopilot_modes import Autopilot, CopterMode, GuidedRole, ardupilot_flight_mode, copter_mode_name
from app.links.telemetry import LinkFlightMode


@pytest.mark.parametrize("value, want", [
    (MavsdkAutopilot.PX4, Autopilot.PX4), (MavsdkAutopilot.ARDUPILOT, Autopilot.ARDUPILOT),
    (MavsdkAutopilot.UNKNOWN, Autopilot.UNKNOWN), (MavsdkAutopilot.GENERIC, Autopilot.UNKNOWN),
    (2, Autopilot.ARDUPILOT), (1, Autopilot.PX4), ("ardupilot", Autopilot.ARDUPILOT)])
def test_the_autopilot_comes_from_mavsdks_reading_of_the_heartbeat(value, want):
    assert Autopilot.from_mavsdk(value) is want


def test_the_autopilot_from_a_heartbeat_and_its_names():
    assert Autopilot.from_heartbeat(12) is Autopilot.PX4
    assert Autopilot.from_heartbeat(3) is Autopilot.ARDUPILOT  # MAV_AUTOPILOT_ARDUPILOTMEGA
    assert Autopilot.from_heartbeat(8) is Autopilot.UNKNOWN  # MAV_AUTOPILOT_INVALID (a ground station)
    assert [a.value for a in Autopilot] == ["px4", "ardupilot", "unknown"]


@pytest.mark.parametrize("custom_mode, want", [
    (4, LinkFlightMode.OFFBOARD),   # GUIDED: MAVSDK's offboard flies it
    (17, LinkFlightMode.HOLD),      # BRAKE: MAVSDK's hold and offboard stop
    (5, LinkFlightMode.HOLD),       # LOITER
    (9, LinkFlightMode.LAND),
    (6, LinkFlightMode.RETURN),     # RTL
    (21, LinkFlightMode.RETURN),    # SMART_RTL
    (27, LinkFlightMode.RETURN),    # AUTO_RTL
    (16, LinkFlightMode.POSCTL),    # POSHOLD
    (0, LinkFlightMode.OTHER),      # STABILIZE, where SITL starts
    (2, LinkFlightMode.OTHER),      # ALT_HOLD
    (3, LinkFlightMode.OTHER),      # AUTO: a mission of the autopilot's own, not ours
    (20, LinkFlightMode.OTHER),     # GUIDED_NOGPS: no velocity setpoints
    (99, LinkFlightMode.OTHER),     # a mode this table does not know
])
def test_ardupilot_modes_as_the_apps(custom_mode, want):
    assert ardupilot_flight_mode(custom_mode) is want


def test_guided_is_takeoff_only_while_taking_off():
    assert ardupilot_flight_mode(CopterMode.GUIDED, taking_off=True) is LinkFlightMode.TAKEOFF
    assert ardupilot_flight_mode(CopterMode.LAND, taking_off=True) is LinkFlightMode.LAND
    assert copter_mode_name(17) == "BRAKE" and copter_mode_name(4) == "GUIDED" and copter_mode_name(99) == "MODE_99"


def test_guided_role_follows_the_links_own_takeoff_then_its_setpoints():
    role = GuidedRole()
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.OFFBOARD  # someone else's GUIDED
    role.took_off()  # arm switched to GUIDED: heartbeats of the mode before still come
    assert role.mode(CopterMode.BRAKE) is LinkFlightMode.HOLD
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.TAKEOFF
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.TAKEOFF  # climbing, then hovering at the altitude
    role.sent_setpoint()  # start_offboard's zero setpoint replaces the take-off
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.OFFBOARD
    assert role.mode(CopterMode.BRAKE) is LinkFlightMode.HOLD  # offboard stop


def test_guided_role_ends_with_guided_and_on_a_refused_command():
    role = GuidedRole()
    role.took_off()
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.TAKEOFF
    assert role.mode(CopterMode.LAND) is LinkFlightMode.LAND  # left GUIDED: the take-off is over
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.OFFBOARD  # a later GUIDED is not the take-off
    role.took_off()
    role.cancel()  # the arm or takeoff was refused
    assert role.mode(CopterMode.GUIDED) is LinkFlightMode.OFFBOARD
