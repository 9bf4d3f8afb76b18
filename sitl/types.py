"""Plain data passed between the simulator's parts (physics, autopilot, MAVLink face).

All vectors are local NED metres (world) or body FRD; times are simulation
seconds (``now_s``), never the wall clock, so lockstep and real time share code.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class FlightMode(enum.Enum):
    """PX4 flight modes with their (main, sub) custom-mode numbers (px4_custom_mode.h)."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    READY = (4, 1)  # AUTO.READY
    TAKEOFF = (4, 2)  # AUTO.TAKEOFF
    HOLD = (4, 3)  # AUTO.LOITER
    MISSION = (4, 4)  # AUTO.MISSION
    RETURN = (4, 5)  # AUTO.RTL
    LAND = (4, 6)  # AUTO.LAND
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT ``custom_mode`` field: ``main << 16 | sub << 24``."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @staticmethod
    def from_main_sub(main: int, sub: int) -> "FlightMode | None":
        for m in FlightMode:
            if m.value == (main, sub):
                return m
        if main == 4 and sub == 0:  # AUTO with no sub mode: PX4 treats it as LOITER
            return FlightMode.HOLD
        return None


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(enum.IntEnum):
    """MAV_RESULT, the answer in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


@dataclass(frozen=True)
class CommandReply:
    result: CommandResult
    reason: str = ""  # a human sentence, sent as STATUSTEXT when not accepted

    @property
    def ok(self) -> bool:
        return self.result == CommandResult.ACCEPTED


class SetpointFrame(enum.Enum):
    LOCAL_NED = 1  # MAV_FRAME_LOCAL_NED: velocity in world NED
    BODY_NED = 8  # MAV_FRAME_BODY_NED (PX4: velocity in the yaw-rotated body frame, FRD)


@dataclass(frozen=True)
class OffboardSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED, reduced to what the simulator honours.

    A ``None`` field was masked out by ``type_mask``. Velocities in
    ``BODY_NED`` are forward/right/down of the heading (PX4's convention).
    """

    frame: SetpointFrame
    velocity_m_s: tuple[float, float, float] | None = None
    position_m: tuple[float, float, float] | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class VehicleState:
    """True rigid-body state (ground truth), world NED / body FRD."""

    position_m: np.ndarray  # (3,) NED
    velocity_m_s: np.ndarray  # (3,) NED
    R_world_body: np.ndarray  # (3, 3)
    angular_velocity_body_rad_s: np.ndarray  # (3,) FRD


@dataclass(frozen=True)
class Telemetry:
    """What the autopilot reports to the outside (odometry, not truth)."""

    time_s: float
    position_m: np.ndarray  # odometry, NED, relative to the EKF origin (home)
    velocity_m_s: np.ndarray  # NED
    attitude_quat_wxyz: np.ndarray  # R_world_body as a quaternion (w, x, y, z), with odometry yaw
    angular_velocity_body_rad_s: np.ndarray
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    battery_voltage_v: float
    battery_remaining_pct: float
    battery_current_a: float
    home_position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    range_down_m: float = math.nan  # downward rangefinder (sitl/physics/rangefinder.py); NaN: none / out of range
    range_limits_m: tuple[float, float] | None = None  # its (min, max); None: no rangefinder
    range_forward_m: float = math.nan  # forward ToF ranger's nearest hit in its cone; NaN: none / out of range
    range_forward_limits_m: tuple[float, float] | None = None  # its (min, max); None: no forward ranger
    range_forward_fov_rad: float = 0.0  # its cone's full angle


@dataclass(frozen=True)
class SimEvent:
    """Something that happened in the simulation, for logs and tests."""

    time_s: float
    kind: str  # e.g. "collision", "mode", "armed", "failsafe", "battery"
    detail: dict = field(default_factory=dict)


class AutopilotPort(Protocol):
    """What the simulated autopilot offers its MAVLink face (and the in-process SimLink).

    ``now_s`` is simulation time. Commands answer at once, as PX4 does with its
    COMMAND_ACK; their effect plays out over the following control steps.
    """

    def telemetry(self) -> Telemetry: ...

    def arm(self, now_s: float) -> CommandReply: ...

    def disarm(self, now_s: float, force: bool = False) -> CommandReply: ...

    def takeoff(self, now_s: float, altitude_m: float | None = None) -> CommandReply: ...

    def land(self, now_s: float) -> CommandReply: ...

    def return_to_launch(self, now_s: float) -> CommandReply: ...

    def set_mode(self, now_s: float, mode: FlightMode) -> CommandReply: ...

    def offboard_setpoint(self, now_s: float, setpoint: OffboardSetpoint) -> None: ...

    def heartbeat(self, now_s: float) -> None: ...  # a ground station's / companion's HEARTBEAT

    def get_param(self, name: str) -> float | None: ...

    def set_param(self, name: str, value: float) -> bool: ...

    def param_names(self) -> list[str]: ...

    def pop_events(self) -> list[SimEvent]: ...
