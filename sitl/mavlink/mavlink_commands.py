"""Decoding of MAVLink commands and offboard setpoints, PX4's way, into ``sitl.types``.

- COMMAND_LONG / COMMAND_INT -> :class:`CommandIn`; vehicle commands (400 arm, 22
  takeoff, 21 land, 20 RTL, 176 DO_SET_MODE) run on the ``AutopilotPort``.
- :class:`DuplicateFilter`: MAVSDK re-sends an unanswered command with the same
  confirmation; a re-send is answered with the first answer, not run again.
- SET_POSITION_TARGET_LOCAL_NED -> ``OffboardSetpoint`` (type_mask and frame as in
  PX4's ``MavlinkReceiver::handle_message_set_position_target_local_ned``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from control.geometry import R_to_euler, quat_to_R
from sitl.types import (AutopilotPort, CommandReply, CommandResult, FlightMode, OffboardSetpoint,
                        SetpointFrame, Telemetry)

FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
DUPLICATE_WINDOW_S = 2.5  # MAVSDK: 4 re-sends 0.5 s apart, then TIMEOUT after ~2 s

# POSITION_TARGET_TYPEMASK bits (a set bit means: ignore that field).
_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_YAW_IGNORE = 1024
_YAW_RATE_IGNORE = 2048

_RELATIVE_ALT_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_FRAME_NAMES = {1: "LOCAL_NED", 7: "LOCAL_OFFSET_NED", 8: "BODY_NED", 9: "BODY_OFFSET_NED"}


@dataclass(frozen=True)
class CommandIn:
    """One COMMAND_LONG or COMMAND_INT; ``params`` are param1..7 (COMMAND_INT: x, y, z as 5..7)."""

    command: int
    params: tuple[float, ...]
    confirmation: int = 0
    frame: int | None = None  # COMMAND_INT only
    source: tuple[int, int] = (0, 0)  # (system id, component id) of the sender

    @staticmethod
    def from_long(msg) -> "CommandIn":
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return CommandIn(msg.command, tuple(float(v) for v in p), msg.confirmation, None,
                         (msg.get_srcSystem(), msg.get_srcComponent()))

    @staticmethod
    def from_int(msg) -> "CommandIn":
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        return CommandIn(msg.command, tuple(float(v) for v in p), 0, msg.frame,
                         (msg.get_srcSystem(), msg.get_srcComponent()))

    def same_request(self, other: "CommandIn") -> bool:
        """Equal command and parameters (NaN equal to NaN, as MAVSDK's takeoff sends)."""
        if self.command != other.command or self.frame != other.frame:
            return False
        return all((a == b) or (math.isnan(a) and math.isnan(b)) for a, b in zip(self.params, other.params))


@dataclass(frozen=True)
class _Seen:
    cmd: CommandIn
    time_s: float
    reply: CommandReply


class DuplicateFilter:
    """Remembers, per sender, its last accepted vehicle command and the answer.

    A request equal to that one, within ``window_s`` of it and with a
    confirmation not lower than it, is a re-send: it gets the cached answer and
    is not run again. A refused command is not remembered (a retry after fixing
    the cause must run), and any other command replaces the remembered one.
    """

    def __init__(self, window_s: float = DUPLICATE_WINDOW_S):
        self.window_s = window_s
        self._seen: dict[tuple, _Seen] = {}

    def cached(self, sender, cmd: CommandIn, now_s: float) -> CommandReply | None:
        seen = self._seen.get((sender, cmd.source))
        if seen is None or not cmd.same_request(seen.cmd):
            return None
        if not 0.0 <= now_s - seen.time_s <= self.window_s or cmd.confirmation < seen.cmd.confirmation:
            return None
        return seen.reply

    def remember(self, sender, cmd: CommandIn, now_s: float, reply: CommandReply) -> None:
        if reply.result in (CommandResult.ACCEPTED, CommandResult.IN_PROGRESS):
            self._seen[(sender, cmd.source)] = _Seen(cmd, now_s, reply)
        else:
            self._seen.pop((sender, cmd.source), None)


def mode_from_custom(main: int, sub: int) -> FlightMode | None:
    return FlightMode.from_main_sub(int(main), int(sub))


def mode_from_custom_mode_field(custom_mode: int) -> FlightMode | None:
    """HEARTBEAT / SET_MODE ``custom_mode`` (main << 16 | sub << 24) -> FlightMode."""
    return mode_from_custom((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def set_mode(port: AutopilotPort, now_s: float, base_mode: int, main: int, sub: int) -> CommandReply:
    """DO_SET_MODE / SET_MODE: only PX4 custom modes (base_mode has CUSTOM_MODE_ENABLED)."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return CommandReply(CommandResult.DENIED, f"mode change denied: base_mode {base_mode} has no custom mode")
    mode = mode_from_custom(main, sub)
    if mode is None:
        return CommandReply(CommandResult.DENIED, f"mode change denied: unknown mode {main}/{sub}")
    return port.set_mode(now_s, mode)


def takeoff_height_m(altitude: float, frame: int | None, home_amsl_m: float) -> float | None:
    """MAV_CMD_NAV_TAKEOFF param7 -> height above home, or None for MIS_TAKEOFF_ALT.

    PX4 reads param7 as AMSL (COMMAND_INT: as its frame says). NaN means "use
    MIS_TAKEOFF_ALT" (MAVSDK sends NaN). A value at or below home's AMSL altitude
    cannot be an AMSL target; it is read as a height above home, as clients
    such as MAVProxy mean it.
    """
    if not math.isfinite(altitude):
        return None
    if frame in _RELATIVE_ALT_FRAMES or altitude <= home_amsl_m:
        height = altitude
    else:
        height = altitude - home_amsl_m
    return height if height > 0.0 else None


def run_vehicle_command(port: AutopilotPort, cmd: CommandIn, now_s: float,
                        home_amsl_m: float) -> CommandReply | None:
    """Run a command that acts on the vehicle; None if ``cmd`` is not one of them."""
    p = cmd.params
    if cmd.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        if p[0] == 1.0:
            return port.arm(now_s)
        if p[0] == 0.0:
            return port.disarm(now_s, force=p[1] == FORCE_DISARM_MAGIC)  # NaN (MAVSDK's default) is no force
        return CommandReply(CommandResult.DENIED, f"arm/disarm: param1 must be 0 or 1, got {p[0]}")
    if cmd.command == mavlink.MAV_CMD_NAV_TAKEOFF:
        return port.takeoff(now_s, takeoff_height_m(p[6], cmd.frame, home_amsl_m))
    if cmd.command == mavlink.MAV_CMD_NAV_LAND:
        return port.land(now_s)
    if cmd.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return port.return_to_launch(now_s)
    if cmd.command == mavlink.MAV_CMD_DO_SET_MODE:
        if not all(math.isfinite(v) for v in p[:3]):
            return CommandReply(CommandResult.DENIED, "mode change denied: non-finite mode")
        return set_mode(port, now_s, int(p[0]), int(p[1]), int(p[2]))
    return None


# --- offboard setpoints -------------------------------------------------------------------------


def _masked(values, mask: int, bits) -> tuple[float, float, float] | None:
    """The fields whose bit is clear; None when all three are ignored; NaN for single ignored axes."""
    used = [not mask & b for b in bits]
    if not any(used):
        return None
    return tuple(float(v) if u else math.nan for v, u in zip(values, used))


def _rotate_yaw(v, yaw_rad: float) -> tuple[float, float, float]:
    """Forward/right/down of the heading -> north/east/down."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def decode_setpoint(msg, tel: Telemetry) -> OffboardSetpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> OffboardSetpoint; None when it controls nothing.

    Frames as PX4: LOCAL_NED (1) as is; LOCAL_OFFSET_NED (7) position relative to
    the current one; BODY_NED (8) and BODY_OFFSET_NED (9) velocity forward/right/
    down of the heading and position relative to the vehicle, rotated by its yaw.
    A velocity-only body setpoint stays ``SetpointFrame.BODY_NED`` (the vehicle
    turns it with its heading); one with a position is resolved to an absolute
    ``LOCAL_NED`` position (and NED velocity) at the current pose. Yaw is absolute.
    Acceleration and force fields are ignored. NaN marks a single ignored axis.
    Raises ValueError for an unsupported frame or an infinite field.
    """
    frame, mask = msg.coordinate_frame, msg.type_mask
    if frame not in _FRAME_NAMES:
        raise ValueError(f"SET_POSITION_TARGET_LOCAL_NED: unsupported coordinate_frame {frame}")
    pos = _masked((msg.x, msg.y, msg.z), mask, _POS_BITS)
    vel = _masked((msg.vx, msg.vy, msg.vz), mask, _VEL_BITS)
    yaw = None if mask & _YAW_IGNORE else float(msg.yaw)
    yaw_rate = None if mask & _YAW_RATE_IGNORE else float(msg.yaw_rate)
    fields = [*(pos or ()), *(vel or ()), *(v for v in (yaw, yaw_rate) if v is not None)]
    if any(math.isinf(v) for v in fields):
        raise ValueError("SET_POSITION_TARGET_LOCAL_NED: infinite field")
    if pos is None and vel is None and yaw is None and yaw_rate is None:
        return None
    body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    if pos is None:
        sp_frame = SetpointFrame.BODY_NED if body else SetpointFrame.LOCAL_NED
        return OffboardSetpoint(sp_frame, velocity_m_s=vel, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
    here = np.asarray(tel.position_m, dtype=float)
    if body:
        heading = R_to_euler(quat_to_R(tel.attitude_quat_wxyz))[2]
        offset = _rotate_yaw(pos, heading)
        pos = tuple(float(h + o) for h, o in zip(here, offset))
        vel = None if vel is None else _rotate_yaw(vel, heading)
    elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
        pos = tuple(float(h + o) for h, o in zip(here, pos))
    return OffboardSetpoint(SetpointFrame.LOCAL_NED, velocity_m_s=vel, position_m=pos,
                            yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
