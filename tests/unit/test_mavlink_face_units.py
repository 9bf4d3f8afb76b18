"""The MAVLink face's pure parts: setpoint and command decoding, stream schedule, telemetry encoders.

No sockets, no threads: messages are built with pymavlink's MAVLink 2 codec and
fed to the decoders, or encoded from ``Telemetry`` and parsed back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from control.geometry import R_to_euler, R_to_quat, euler_to_R
from sitl.mavlink import mavlink_streams as streams
from sitl.mavlink.mavlink_commands import CommandIn, DuplicateFilter, decode_setpoint, takeoff_height_m
from sitl.types import CommandReply, CommandResult, SetpointFrame

from fake_autopilot import FakeAutopilot

HOME_AMSL_M = streams.HOME_ALT_AMSL_M
BODY_VELOCITY_YAW_RATE_MASK = 1479  # what MAVSDK's set_velocity_body sends


def _setpoint_msg(frame, mask, pos=(0, 0, 0), vel=(0, 0, 0), yaw=0.0, yaw_rate=0.0):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *pos, *vel, 0, 0, 0,
                                                                 yaw, yaw_rate)


def _tel(yaw_rad=0.0, position_m=(0.0, 0.0, 0.0)):
    ap = FakeAutopilot()
    ap.yaw_rad, ap.position_m = yaw_rad, np.array(position_m, dtype=float)
    return ap.telemetry()


def test_setpoint_body_velocity_and_yaw_rate_as_mavsdk_sends_it():
    sp = decode_setpoint(_setpoint_msg(8, BODY_VELOCITY_YAW_RATE_MASK, vel=(1.0, -0.5, 0.2), yaw=3.0,
                                       yaw_rate=0.4), _tel())
    assert sp.frame == SetpointFrame.BODY_NED and sp.velocity_m_s == pytest.approx((1.0, -0.5, 0.2))
    assert sp.yaw_rate_rad_s == pytest.approx(0.4) and sp.yaw_rad is None and sp.position_m is None


@pytest.mark.parametrize("frame, expected", [
    (mavlink.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -3.0)),
    (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, (11.0, 22.0, -4.0)),
    (mavlink.MAV_FRAME_BODY_NED, (10.0 - 2.0, 20.0 + 1.0, -4.0)),  # heading east: forward is +east
    (mavlink.MAV_FRAME_BODY_OFFSET_NED, (10.0 - 2.0, 20.0 + 1.0, -4.0)),
])
def test_setpoint_positions_resolve_to_local_ned(frame, expected):
    mask = 0b110111111000  # position only
    sp = decode_setpoint(_setpoint_msg(frame, mask, pos=(1.0, 2.0, -3.0)), _tel(math.pi / 2, (10.0, 20.0, -1.0)))
    assert sp.frame == SetpointFrame.LOCAL_NED and sp.velocity_m_s is None
    assert sp.position_m == pytest.approx(expected)


def test_setpoint_partial_masks_and_bad_frames():
    sp = decode_setpoint(_setpoint_msg(1, 0b101111000011, pos=(5, 6, -2), vel=(1, 2, 0), yaw=0.7), _tel())
    assert math.isnan(sp.position_m[0]) and math.isnan(sp.position_m[1]) and sp.position_m[2] == -2.0
    assert sp.velocity_m_s == (1.0, 2.0, 0.0) and sp.yaw_rad == pytest.approx(0.7) and sp.yaw_rate_rad_s is None
    assert decode_setpoint(_setpoint_msg(1, 0b110111111111), _tel()) is None  # controls nothing
    with pytest.raises(ValueError, match="coordinate_frame 0"):
        decode_setpoint(_setpoint_msg(0, BODY_VELOCITY_YAW_RATE_MASK), _tel())
    with pytest.raises(ValueError, match="infinite"):
        decode_setpoint(_setpoint_msg(8, BODY_VELOCITY_YAW_RATE_MASK, vel=(math.inf, 0, 0)), _tel())


@pytest.mark.parametrize("altitude, frame, expected", [
    (math.nan, None, None),
    (HOME_AMSL_M + 5.0, None, 5.0),
    (HOME_AMSL_M + 5.0, mavlink.MAV_FRAME_GLOBAL_INT, 5.0),
    (7.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 7.0),
    (7.0, None, 7.0),  # below home: cannot be AMSL, read as a height above home
    (0.0, None, None),
])
def test_takeoff_height(altitude, frame, expected):
    assert takeoff_height_m(altitude, frame, HOME_AMSL_M) == expected


def test_duplicate_filter_window_and_confirmation():
    f, addr = DuplicateFilter(window_s=2.0), ("127.0.0.1", 1)
    nan_takeoff = CommandIn(22, (math.nan,) * 7, 0, None, (255, 190))
    reply = CommandReply(CommandResult.ACCEPTED)
    f.remember(addr, nan_takeoff, 10.0, reply)
    assert f.cached(addr, nan_takeoff, 11.0) is reply  # NaN params equal
    assert f.cached(addr, nan_takeoff, 12.5) is None  # outside the window
    assert f.cached(("127.0.0.1", 2), nan_takeoff, 11.0) is None  # another sender
    f.remember(addr, CommandIn(22, (math.nan,) * 7, 3, None, (255, 190)), 20.0, reply)
    assert f.cached(addr, nan_takeoff, 20.5) is None  # confirmation went back: a new request
    land = CommandIn(21, (0.0,) * 7, 0, None, (255, 190))
    f.remember(addr, land, 21.0, reply)
    assert f.cached(addr, CommandIn(22, (math.nan,) * 7, 3, None, (255, 190)), 21.5) is None  # land came between
    f.remember(addr, nan_takeoff, 22.0, CommandReply(CommandResult.DENIED, "no"))
    assert f.cached(addr, nan_takeoff, 22.1) is None and f.cached(addr, land, 22.1) is None  # refusals run again


def test_schedule_rates_without_bursts_and_interval_semantics():
    sched = streams.StreamSchedule({30: 50.0, 0: 1.0})
    times = np.arange(0.0, 2.0, 0.001)
    counts = {30: 0, 0: 0}
    for t in times:
        for mid in sched.due(t):
            counts[mid] += 1
    assert counts == {30: 100, 0: 2}
    assert sched.due(10.0) == [30, 0] and sched.due(10.001) == []  # a stall sends once, not a burst
    sched.set_interval(31, 100_000)
    sched.set_interval(30, -1)
    sched.set_interval(0, 0)
    assert sched.interval_s(31) == pytest.approx(0.1) and sched.interval_s(30) is None
    assert sched.interval_s(0) == 1.0


def _roundtrip(msg):
    tx, rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 255, 190)
    return rx.parse_buffer(msg.pack(tx))[0]


def test_telemetry_encoders_round_trip():
    rng = np.random.default_rng(7)
    mav = mavlink.MAVLink(None, 1, 1)
    origin = streams.GeoOrigin()
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi)
        tel = _tel()
        tel = type(tel)(**{**tel.__dict__, "attitude_quat_wxyz": R_to_quat(euler_to_R(roll, pitch, yaw)),
                           "position_m": np.array([1000.0, -500.0, -12.0])})
        att = _roundtrip(streams.encode(mavlink.MAVLINK_MSG_ID_ATTITUDE, mav, tel, 12.345, origin))
        assert (att.roll, att.pitch, att.yaw) == pytest.approx((roll, pitch, yaw), abs=1e-5)
        assert att.time_boot_ms == 12345
    gp = _roundtrip(streams.encode(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav, tel, 0.0, origin))
    assert gp.lat / 1e7 - streams.HOME_LAT_DEG == pytest.approx(math.degrees(1000.0 / streams.EARTH_RADIUS_M), rel=1e-4)
    assert gp.lon < streams.HOME_LON_DEG * 1e7 and gp.relative_alt == 12000 and gp.alt == 500000
    assert gp.hdg == round(math.degrees(yaw) * 100) % 36000
    est = _roundtrip(streams.encode(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mav, tel, 0.0, origin))
    assert est.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert R_to_euler(euler_to_R(0.1, 0.2, 0.3)) == pytest.approx((0.1, 0.2, 0.3))
    ds_id = mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR
    assert streams.encode(ds_id, mav, tel, 0.0, origin) is None  # no rangefinder, no message
    ranged = type(tel)(**{**tel.__dict__, "range_down_m": 1.234, "range_limits_m": (0.05, 8.0)})
    [ds] = [_roundtrip(m) for m in streams.encode(ds_id, mav, ranged, 1.5, origin)]
    assert (ds.current_distance, ds.min_distance, ds.max_distance) == (123, 5, 800)
    assert ds.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270 and ds.time_boot_ms == 1500 and ds.id == 0
    out = type(tel)(**{**ranged.__dict__, "range_down_m": float("nan")})
    assert _roundtrip(streams.encode(ds_id, mav, out, 0.0, origin)[0]).current_distance == 801  # > max: invalid
    # with the forward ranger too: a second instance, facing forward, with its cone
    both = type(tel)(**{**ranged.__dict__, "range_forward_m": 0.567, "range_forward_limits_m": (0.04, 4.0),
                        "range_forward_fov_rad": 0.47})
    down, fwd = (_roundtrip(m) for m in streams.encode(ds_id, mav, both, 1.5, origin))
    assert down.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270 and down.current_distance == 123
    assert (fwd.id, fwd.orientation, fwd.current_distance, fwd.min_distance, fwd.max_distance) == (
        1, mavlink.MAV_SENSOR_ROTATION_NONE, 57, 4, 400)
    assert fwd.horizontal_fov == pytest.approx(0.47) and fwd.vertical_fov == pytest.approx(0.47)
