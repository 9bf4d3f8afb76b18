"""Telemetry as PX4 streams it: MAVLink messages built from ``sitl.types.Telemetry``.

Pure encoders (``Telemetry`` -> pymavlink message) and the per-link schedule of
message intervals that ``SET_MESSAGE_INTERVAL`` (MAV_CMD 511) changes.
Rates follow PX4's ``mavlink_main.cpp`` stream tables in spirit: the offboard
(onboard-API) link gets attitude at ~50 Hz and local position at ~30 Hz, the
ground-station link much less. Times derive from simulation time ``now_s``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from control.geometry import R_to_euler, quat_to_R
from sitl.types import FlightMode, Telemetry

# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich, Irchel park.
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_AMSL_M = 488.0
EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH

PROTOCOL_VERSION_ID = 300  # not in pymavlink 2.4.50's dialects; packed by hand below
PX4_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # v1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL

# Streams of the offboard link (PX4 "onboard" mode) and of the GCS link ("normal"), in Hz.
OFFBOARD_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 20.0,  # one per rangefinder fitted (sitl/physics/rangefinder.py)
}
GCS_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 2.0,
}

# SYS_STATUS sensor bits PX4 reports present, enabled and healthy in SITL; MAVSDK's
# health (calibration, position, armable) is read from these.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


@dataclass(frozen=True)
class GeoOrigin:
    """The EKF origin (local NED (0, 0, 0)) on the globe; flat-earth projection around it."""

    lat_deg: float = HOME_LAT_DEG
    lon_deg: float = HOME_LON_DEG
    alt_amsl_m: float = HOME_ALT_AMSL_M

    def ned_to_lla(self, p_ned) -> tuple[float, float, float]:
        """Local NED metres -> (lat_deg, lon_deg, alt_amsl_m); metre accuracy over kilometres."""
        n, e, d = (float(v) for v in p_ned)
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_amsl_m - d


class StreamSchedule:
    """Message intervals of one link and when each is next due (simulation seconds).

    ``set_interval`` follows MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores
    the default, a positive value is the interval in microseconds.
    """

    def __init__(self, default_rates_hz: dict[int, float]):
        self._default_s = {mid: 1.0 / hz for mid, hz in default_rates_hz.items()}
        self._interval_s = dict(self._default_s)
        self._next_s: dict[int, float] = {}

    def interval_s(self, msg_id: int) -> float | None:
        return self._interval_s.get(msg_id)

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        if interval_us < 0:
            self._interval_s.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self._default_s:
                self._interval_s[msg_id] = self._default_s[msg_id]
            else:
                self._interval_s.pop(msg_id, None)
        else:
            self._interval_s[msg_id] = interval_us * 1e-6
        self._next_s.pop(msg_id, None)  # a new rate starts now

    def due(self, now_s: float) -> list[int]:
        """Ids whose interval has elapsed; advances their next time (no bursts after a stall)."""
        out = []
        for msg_id, period_s in self._interval_s.items():
            next_s = self._next_s.get(msg_id)
            if next_s is not None and next_s - now_s > period_s:  # the clock went back: a new run
                next_s = None
            if next_s is None or now_s >= next_s:
                out.append(msg_id)
                nxt = now_s + period_s if next_s is None else next_s + period_s
                self._next_s[msg_id] = nxt if nxt > now_s else now_s + period_s
        return out

    def restart(self, msg_id: int, now_s: float) -> None:
        """Count the period of ``msg_id`` from ``now_s`` (after an extra, unscheduled send)."""
        period_s = self._interval_s.get(msg_id)
        if period_s is not None:
            self._next_s[msg_id] = now_s + period_s


def time_boot_ms(now_s: float) -> int:
    return int(round(now_s * 1000.0)) & 0xFFFFFFFF


def heartbeat(mav, tel: Telemetry):
    """HEARTBEAT as PX4 sends it (MAVSDK reads armed state and flight mode only from here)."""
    base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if tel.armed:
        base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    status = mavlink.MAV_STATE_ACTIVE if tel.armed else mavlink.MAV_STATE_STANDBY
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode,
                                tel.mode.custom_mode, status)


def _euler(tel: Telemetry) -> tuple[float, float, float]:
    return R_to_euler(quat_to_R(tel.attitude_quat_wxyz))


def _attitude(mav, tel, now_s, origin):
    roll, pitch, yaw = _euler(tel)
    p, q, r = (float(v) for v in tel.angular_velocity_body_rad_s)
    return mav.attitude_encode(time_boot_ms(now_s), roll, pitch, yaw, p, q, r)


def _attitude_quaternion(mav, tel, now_s, origin):
    w, x, y, z = (float(v) for v in tel.attitude_quat_wxyz)
    p, q, r = (float(v) for v in tel.angular_velocity_body_rad_s)
    return mav.attitude_quaternion_encode(time_boot_ms(now_s), w, x, y, z, p, q, r, [0.0] * 4)


def _local_position(mav, tel, now_s, origin):
    x, y, z = (float(v) for v in tel.position_m)
    vx, vy, vz = (float(v) for v in tel.velocity_m_s)
    return mav.local_position_ned_encode(time_boot_ms(now_s), x, y, z, vx, vy, vz)


def _heading_cdeg(tel: Telemetry) -> int:
    return int(round(math.degrees(_euler(tel)[2]) * 100.0)) % 36000


def _global_position(mav, tel, now_s, origin):
    lat, lon, alt = origin.ned_to_lla(tel.position_m)
    rel_m = float(tel.home_position_m[2] - tel.position_m[2])
    vx, vy, vz = (int(round(float(v) * 100.0)) for v in tel.velocity_m_s)
    return mav.global_position_int_encode(time_boot_ms(now_s), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          int(round(alt * 1000.0)), int(round(rel_m * 1000.0)),
                                          vx, vy, vz, _heading_cdeg(tel))


def _gps_raw(mav, tel, now_s, origin):
    lat, lon, alt = origin.ned_to_lla(tel.position_m)
    v = np.asarray(tel.velocity_m_s, dtype=float)
    ground_cm_s = int(round(float(np.hypot(v[0], v[1])) * 100.0))
    cog_cdeg = int(round(math.degrees(math.atan2(v[1], v[0])) * 100.0)) % 36000 if ground_cm_s > 0 else 65535
    return mav.gps_raw_int_encode(int(round(now_s * 1e6)), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                  int(round(lon * 1e7)), int(round(alt * 1000.0)), 80, 120, ground_cm_s,
                                  cog_cdeg, 12)


def _altitude(mav, tel, now_s, origin):
    down_m = float(tel.position_m[2])
    amsl_m = origin.alt_amsl_m - down_m
    rel_m = float(tel.home_position_m[2]) - down_m
    return mav.altitude_encode(int(round(now_s * 1e6)), amsl_m, amsl_m, -down_m, rel_m, -down_m, -down_m)


def _vfr_hud(mav, tel, now_s, origin):
    v = np.asarray(tel.velocity_m_s, dtype=float)
    speed_m_s = float(np.hypot(v[0], v[1]))
    alt_m = origin.alt_amsl_m - float(tel.position_m[2])
    # Throttle is not in Telemetry; 0 rather than an invented number.
    return mav.vfr_hud_encode(speed_m_s, speed_m_s, _heading_cdeg(tel) // 100, 0, alt_m, -float(v[2]))


def _extended_sys_state(mav, tel, now_s, origin):
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(tel.landed_state))


def _sys_status(mav, tel, now_s, origin):
    return mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS, 0, int(round(tel.battery_voltage_v * 1000.0)),
                                 int(round(tel.battery_current_a * 100.0)), int(round(tel.battery_remaining_pct)),
                                 0, 0, 0, 0, 0, 0)


def _battery_status(mav, tel, now_s, origin):
    voltages = [int(round(tel.battery_voltage_v * 1000.0))] + [65535] * 9  # total in cell 1: cells unknown
    return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                     32767, voltages, int(round(tel.battery_current_a * 100.0)), -1, -1,
                                     int(round(tel.battery_remaining_pct)))


def _distance_sensor(mav, tel, now_s, origin):
    """One DISTANCE_SENSOR per rangefinder fitted (None without any): the downward lidar (id 0,
    PITCH_270) and the forward ranger (id 1, ROTATION_NONE, with its field of view). Out of range
    reads max + 1 cm (MAVLink: invalid)."""
    sensors = ((0, tel.range_down_m, tel.range_limits_m, mavlink.MAV_DISTANCE_SENSOR_LASER,
                mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0.0),
               (1, tel.range_forward_m, tel.range_forward_limits_m, mavlink.MAV_DISTANCE_SENSOR_INFRARED,
                mavlink.MAV_SENSOR_ROTATION_NONE, tel.range_forward_fov_rad))
    out = []
    for sensor_id, r, limits, kind, orientation, fov_rad in sensors:
        if limits is None:
            continue
        lo_cm, hi_cm = (int(round(x * 100.0)) for x in limits)
        cur_cm = int(round(float(r) * 100.0)) if math.isfinite(r) else hi_cm + 1
        out.append(mav.distance_sensor_encode(time_boot_ms(now_s), lo_cm, hi_cm, min(cur_cm, 65534), kind,
                                              sensor_id, orientation, 255, fov_rad, fov_rad))
    return out or None


def _home_position(mav, tel, now_s, origin):
    home = np.asarray(tel.home_position_m, dtype=float)
    lat, lon, alt = origin.ned_to_lla(home)
    return mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
                                    float(home[0]), float(home[1]), float(home[2]), [1.0, 0.0, 0.0, 0.0],
                                    0.0, 0.0, 0.0, int(round(now_s * 1e6)))


def autopilot_version(mav, system_id: int):
    """AUTOPILOT_VERSION (answer to REQUEST_MESSAGE 148 and MAV_CMD 520)."""
    uid = 0x4D41_5649_0000_0000 | system_id  # stable per system id
    return mav.autopilot_version_encode(_CAPABILITIES, PX4_FLIGHT_SW_VERSION, 0, 0, 0,
                                        [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300): MAVLink 2 spoken; absent from pymavlink 2.4.50, so packed here."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217  # MAVLINK_MSG_ID_PROTOCOL_VERSION_CRC
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200):
        super().__init__(self.id, self.msgname)
        self.version, self.min_version, self.max_version = version, min_version, max_version

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, bytes(8), bytes(8))
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=False)


# Messages built from telemetry, by id; HEARTBEAT is built apart (no time, no origin).
ENCODERS = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: _altitude,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: _distance_sensor,
}


def encode(msg_id: int, mav, tel: Telemetry, now_s: float, origin: GeoOrigin, system_id: int = 1):
    """The message ``msg_id`` for the current telemetry (a list of them where several instances exist,
    e.g. one DISTANCE_SENSOR per rangefinder), or None if this face cannot produce it."""
    if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(mav, tel)
    if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version(mav, system_id)
    if msg_id == PROTOCOL_VERSION_ID:
        return ProtocolVersionMessage()
    fn = ENCODERS.get(msg_id)
    return None if fn is None else fn(mav, tel, now_s, origin)


def mode_state(tel: Telemetry) -> tuple[bool, FlightMode]:
    """What the heartbeat shows; a change of it earns an extra heartbeat."""
    return bool(tel.armed), tel.mode
