"""The MAVLink face seen from a pymavlink ground station (its pure parts: test_mavlink_face_units.py).

The rig: a ``mavutil`` connection bound on a free port (the face's gcs_port),
the face with local ports 0, and a real-time loop thread driving a kinematic
fake autopilot (simulation time = wall time).
"""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from config.loader import ConfigError
from config.schema import MavlinkConfig
from sitl.mavlink import mavlink_streams as streams
from sitl.mavlink.mavlink_face import MavlinkFace, PortInUseError
from sitl.types import FlightMode, SetpointFrame, SimEvent

from fake_autopilot import FakeAutopilot, RealtimeLoop

HOME_AMSL_M = streams.HOME_ALT_AMSL_M
BODY_VELOCITY_YAW_RATE_MASK = 1479  # what MAVSDK's set_velocity_body sends


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Gcs:
    """A pymavlink ground station on ``udpin:127.0.0.1:port`` (it answers whoever sent last)."""

    def __init__(self, device: str):
        self.conn = mavutil.mavlink_connection(device, source_system=255, source_component=190, dialect="common")
        self.mav = self.conn.mav

    def recv(self, kind: str, timeout_s: float = 3.0, where=lambda m: True):
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=kind, blocking=True, timeout=left)
            if msg is not None and where(msg):
                return msg
        return None

    def command(self, cmd: int, *params: float, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, confirmation, *p)

    def ack(self, cmd: int, timeout_s: float = 2.0):
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)

    def heartbeat_with(self, mode: FlightMode, timeout_s: float = 3.0):
        return self.recv("HEARTBEAT", timeout_s, lambda m: m.custom_mode == mode.custom_mode)

    def body_velocity(self, forward_m_s: float, yaw_rate_rad_s: float = 0.0) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_BODY_NED,
                                                    BODY_VELOCITY_YAW_RATE_MASK, 0, 0, 0, forward_m_s, 0, 0,
                                                    0, 0, 0, 0, yaw_rate_rad_s)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def rig():
    saved = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"  # mavutil speaks MAVLink 2 with dialect "common"
    gcs_port = free_udp_port()
    gcs = Gcs(f"udpin:127.0.0.1:{gcs_port}")
    cfg = MavlinkConfig(offboard_port=free_udp_port(), gcs_port=gcs_port, offboard_local_port=0, gcs_local_port=0)
    ap = FakeAutopilot()
    face = MavlinkFace(ap, cfg)
    loop = RealtimeLoop(face, ap.step)
    try:
        with loop:
            assert gcs.conn.wait_heartbeat(timeout=3.0) is not None
            yield ap, face, gcs, loop
    finally:
        face.close()
        gcs.close()
        if saved is None:
            os.environ.pop("MAVLINK20", None)


def arm(gcs: Gcs) -> None:
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_ACCEPTED


# --- over the network -------------------------------------------------------------------------------


def test_heartbeat_is_a_px4_quadrotor_at_1_hz(rig):
    ap, face, gcs, loop = rig
    beats = []
    end = time.monotonic() + 3.3
    while time.monotonic() < end:
        hb = gcs.recv("HEARTBEAT", end - time.monotonic())
        if hb is not None:
            beats.append((time.monotonic(), hb))
    assert 3 <= len(beats) <= 4
    gaps = np.diff([t for t, _ in beats])
    assert np.all(np.abs(gaps - 1.0) < 0.2), gaps
    for _, hb in beats:
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # disarmed
        assert hb.custom_mode == FlightMode.HOLD.custom_mode
        assert hb.system_status == mavlink.MAV_STATE_STANDBY
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_mode_changes_show_in_an_extra_heartbeat(rig):
    ap, face, gcs, loop = rig
    gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 3, 0)  # MAVSDK's form: base 129, POSCTL 3/0
    assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    assert gcs.heartbeat_with(FlightMode.POSCTL, 2.0) is not None
    assert time.monotonic() - t0 < 0.3  # not the next 1 Hz beat
    gcs.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, FlightMode.HOLD.custom_mode)
    assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat_with(FlightMode.HOLD, 0.5) is not None
    arm(gcs)
    hb = gcs.recv("HEARTBEAT", 0.5, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert ap.mode == FlightMode.HOLD and ap.armed


@pytest.mark.parametrize("cmd", [mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 31000])
def test_unsupported_commands_are_acked_unsupported(rig, cmd):
    ap, face, gcs, loop = rig
    gcs.command(cmd, 1, 2, 3)
    assert gcs.ack(cmd).result == mavlink.MAV_RESULT_UNSUPPORTED
    gcs.mav.command_int_send(1, 1, 0, cmd, 0, 0, 1, 2, 3, 4, 0, 0, 0)
    assert gcs.ack(cmd).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_duplicate_command_is_acked_each_time_and_applied_once(rig):
    ap, face, gcs, loop = rig
    for _ in range(3):  # MAVSDK's re-sends keep the confirmation
        gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=0)
    acks = [gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) for _ in range(3)]
    assert all(a is not None and a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks)
    assert [c for c, _ in ap.calls].count("arm") == 1
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # a new request after a different one
    assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) and gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [c for c, _ in ap.calls] == ["arm", "disarm", "arm"]


def test_nan_params_never_take_the_link_down(rig):
    """MAVSDK's disarm sends param2 = NaN; a NaN mode is refused; the face keeps answering."""
    ap, face, gcs, loop = rig
    arm(gcs)
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, float("nan"))
    assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert [c for c, _ in ap.calls].count("disarm") == 1 and not ap.telemetry().armed
    gcs.command(mavlink.MAV_CMD_DO_SET_MODE, float("nan"), float("nan"), 0)
    assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_DENIED
    assert gcs.recv("HEARTBEAT", 3.0) is not None  # still alive


def test_offboard_needs_setpoints_and_falls_back_on_their_loss(rig):
    ap, face, gcs, loop = rig
    gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_DENIED
    text = gcs.recv("STATUSTEXT", 1.0)
    assert text is not None and "Offboard" in text.text and text.severity == mavlink.MAV_SEVERITY_CRITICAL
    for _ in range(5):
        gcs.body_velocity(0.5)
        time.sleep(0.05)
    gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat_with(FlightMode.OFFBOARD, 0.5) is not None
    sp = ap.setpoint
    assert sp.frame == SetpointFrame.BODY_NED and sp.velocity_m_s == (0.5, 0.0, 0.0)
    assert sp.yaw_rate_rad_s == 0.0 and sp.yaw_rad is None and sp.position_m is None
    # setpoints stop: COM_OF_LOSS_T (1 s) later the port holds and the face tells why
    text = gcs.recv("STATUSTEXT", 3.0, lambda m: m.text.startswith("Failsafe"))
    assert text is not None and "setpoints lost" in text.text
    assert gcs.heartbeat_with(FlightMode.HOLD, 1.0) is not None
    time.sleep(0.05)
    assert any(ev.kind == "failsafe" for ev in loop.events)  # handed on to the owner too


def test_takeoff_altitude_nan_amsl_and_relative(rig):
    ap, face, gcs, loop = rig
    arm(gcs)
    gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)  # MAVSDK: MIS_TAKEOFF_ALT
    assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF).result == mavlink.MAV_RESULT_ACCEPTED
    assert ap.target_down_m == -ap.params["MIS_TAKEOFF_ALT"]
    gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_AMSL_M + 3.0)
    assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF).result == mavlink.MAV_RESULT_ACCEPTED
    assert ap.target_down_m == pytest.approx(-3.0)
    gcs.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_TAKEOFF,
                             0, 0, 0, 0, 0, math.nan, 0, 0, 4.0)
    assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF).result == mavlink.MAV_RESULT_ACCEPTED
    assert ap.target_down_m == pytest.approx(-4.0)
    assert gcs.heartbeat_with(FlightMode.TAKEOFF, 1.5) is not None
    gcs.command(mavlink.MAV_CMD_NAV_LAND)
    assert gcs.ack(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
    gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert gcs.ack(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat_with(FlightMode.RETURN, 0.5) is not None


def test_params_list_read_and_set(rig):
    ap, face, gcs, loop = rig
    gcs.mav.param_request_list_send(1, 1)
    values = [gcs.recv("PARAM_VALUE", 1.0) for _ in ap.param_names()]
    assert [v.param_id for v in values] == ap.param_names()
    assert [v.param_index for v in values] == list(range(len(values)))
    assert all(v.param_count == len(values) and v.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for v in values)
    gcs.mav.param_request_read_send(1, 1, b"", 1)
    assert gcs.recv("PARAM_VALUE", 1.0).param_id == ap.param_names()[1]
    gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    assert gcs.recv("PARAM_VALUE", 1.0).param_value == pytest.approx(1.0)
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.5, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = gcs.recv("PARAM_VALUE", 1.0)
    assert (pv.param_id, pv.param_value) == ("MIS_TAKEOFF_ALT", pytest.approx(4.5))
    assert ap.params["MIS_TAKEOFF_ALT"] == pytest.approx(4.5)
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", -1.0, mavlink.MAV_PARAM_TYPE_REAL32)  # refused by the port
    assert gcs.recv("PARAM_VALUE", 1.0).param_value == pytest.approx(4.5)
    assert "rejected" in gcs.recv("STATUSTEXT", 1.0).text
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("STATUSTEXT", 1.0).text == "unknown parameter NO_SUCH_PARAM"


def test_message_requests_and_intervals(rig):
    ap, face, gcs, loop = rig
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert gcs.ack(mavlink.MAV_CMD_REQUEST_MESSAGE).result == mavlink.MAV_RESULT_ACCEPTED
    av = gcs.recv("AUTOPILOT_VERSION", 1.0)
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.flight_sw_version >> 24 == 1
    gcs.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert gcs.ack(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("AUTOPILOT_VERSION", 1.0) is not None
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    home = gcs.recv("HOME_POSITION", 1.0)
    assert home.latitude == round(streams.HOME_LAT_DEG * 1e7) and home.altitude == round(HOME_AMSL_M * 1e3)
    gcs.command(mavlink.MAV_CMD_GET_HOME_POSITION)
    assert gcs.ack(mavlink.MAV_CMD_GET_HOME_POSITION).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("HOME_POSITION", 1.0).longitude == round(streams.HOME_LON_DEG * 1e7)
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert gcs.ack(mavlink.MAV_CMD_REQUEST_MESSAGE).result == mavlink.MAV_RESULT_UNSUPPORTED
    gcs.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
    assert gcs.ack(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION).result == mavlink.MAV_RESULT_ACCEPTED
    pv = gcs.recv("UNKNOWN_300", 1.0)  # PROTOCOL_VERSION is not in pymavlink 2.4.50's dialects
    assert pv is not None and int.from_bytes(pv.data[10:12], "little") == 200  # after the 10-byte header

    def attitude_rate_hz(window_s: float = 1.0) -> float:
        gcs.recv("ATTITUDE", 0.5)
        n, end = 0, time.monotonic() + window_s
        while gcs.recv("ATTITUDE", end - time.monotonic()) is not None:
            n += 1
        return n / window_s

    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000)
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
    assert 4 <= attitude_rate_hz() <= 6
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
    assert attitude_rate_hz(0.5) == 0
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)  # PX4's default back
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) is not None
    assert abs(attitude_rate_hz() - streams.GCS_RATES_HZ[mavlink.MAVLINK_MSG_ID_ATTITUDE]) <= 3


def test_a_second_station_that_writes_is_answered(rig):
    ap, face, gcs, loop = rig
    other = Gcs(f"udpout:127.0.0.1:{face.local_ports.gcs}")
    try:
        other.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = other.recv("HEARTBEAT", 2.5, lambda m: m.autopilot == mavlink.MAV_AUTOPILOT_PX4)
        assert hb is not None
        other.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert other.ack(mavlink.MAV_CMD_DO_SET_SERVO) is not None
    finally:
        other.close()
    assert gcs.recv("HEARTBEAT", 1.5) is not None  # the default destination keeps its stream


def test_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("0.0.0.0", 0))
        busy = taken.getsockname()[1]
        cfg = MavlinkConfig(offboard_local_port=0, gcs_local_port=busy)
        with pytest.raises(PortInUseError, match=f"{busy}.*gcs_local_port") as info:
            MavlinkFace(FakeAutopilot(), cfg)
        assert isinstance(info.value, OSError) and info.value.port == busy
    with MavlinkFace(FakeAutopilot(), MavlinkConfig(offboard_local_port=0, gcs_local_port=busy)) as face:
        assert face.local_ports.gcs == busy and face.local_ports.offboard not in (0, busy)
    with pytest.raises(ConfigError, match="mavlink.host"):
        MavlinkFace(FakeAutopilot(), MavlinkConfig(host="no-such-host.invalid", offboard_local_port=0,
                                                   gcs_local_port=0))


def test_ping_is_answered_to_the_sender(rig):
    ap, face, gcs, loop = rig
    gcs.mav.ping_send(123456, 7, 0, 0)
    pong = gcs.recv("PING", 1.0)
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456, 7, 255, 190)


# --- lockstep: no thread, simulation time far from wall time ------------------------------------------


class RawStation:
    """A bare UDP socket and a MAVLink 2 parser, to read what a face sent without a loop."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 255, 190)

    def drain(self) -> list:
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return out
            out += self.mav.parse_buffer(data) or []


@pytest.fixture
def lockstep():
    station = RawStation()
    ap = FakeAutopilot()
    cfg = MavlinkConfig(offboard_port=free_udp_port(), gcs_port=station.port, offboard_local_port=0,
                        gcs_local_port=0)
    with MavlinkFace(ap, cfg) as face:
        yield ap, face, station
    station.sock.close()


def test_rates_and_stamps_follow_simulation_time(lockstep):
    ap, face, station = lockstep
    t0_s, dt_s = 1000.0, 0.004
    for i in range(500):  # 2 s of simulation, run as fast as it goes
        face.send_due(t0_s + i * dt_s)
    msgs = station.drain()
    count = {k: sum(m.get_type() == k for m in msgs) for k in ("HEARTBEAT", "ATTITUDE", "SYS_STATUS")}
    gcs = {k: streams.GCS_RATES_HZ[getattr(mavlink, f"MAVLINK_MSG_ID_{k}")] for k in count}
    assert count == {k: round(2.0 * hz) for k, hz in gcs.items()}
    stamps = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
    assert stamps[0] == 1_000_000 and np.allclose(np.diff(stamps), 1000 / gcs["ATTITUDE"], atol=4)
    with pytest.raises(TypeError, match="now_s"):
        face.poll()


def test_clock_and_long_statustext_in_chunks(lockstep):
    ap, face, station = lockstep
    sim_s = [5.0]
    clocked = MavlinkFace(ap, MavlinkConfig(offboard_port=free_udp_port(), gcs_port=station.port,
                                            offboard_local_port=0, gcs_local_port=0), clock=lambda: sim_s[0])
    with clocked:
        reason = "offboard setpoints lost for 1.0 s; holding position until the operator takes over again"
        ap._events.append(SimEvent(5.0, "failsafe", {"reason": reason}))
        clocked.send_due()
        texts = [m for m in station.drain() if m.get_type() == "STATUSTEXT"]
        assert clocked.pop_events()[0].detail["reason"] == reason
    assert len(texts) == 2 and texts[0].id == texts[1].id != 0 and [t.chunk_seq for t in texts] == [0, 1]
    assert texts[0].severity == mavlink.MAV_SEVERITY_CRITICAL
    assert "".join(t.text for t in texts) == f"Failsafe: {reason}"
