"""The simulator's MAVLink face: a PX4 SITL endpoint in front of an ``AutopilotPort``.

Like PX4 SITL (``mavlink start -u 14580 -r 4000000 -o 14540 -m onboard`` and
``-u 18570 -o 14550`` for a ground station), it binds two local UDP ports and
sends to ``cfg.host:cfg.offboard_port`` (where MAVSDK's ``udpin://0.0.0.0:14540``
listens) and ``cfg.host:cfg.gcs_port``; whoever writes to a socket is answered
too. MAVLink 2 via pymavlink's codec, non-blocking sockets, one thread: the
owner calls :meth:`MavlinkFace.poll` and :meth:`MavlinkFace.send_due` from its
loop with simulation time ``now_s``.

Handled: COMMAND_LONG / COMMAND_INT (ack for every one; 400, 22, 21, 20, 176,
511, 512, 519, 520, 410; anything else UNSUPPORTED), SET_MODE, SET_POSITION_TARGET_
LOCAL_NED, PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, TIMESYNC, PING.
"""

from __future__ import annotations

import logging
import math
import select
import socket
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from config.loader import ConfigError
from config.schema import MavlinkConfig
from sitl.mavlink import mavlink_streams as streams
from sitl.mavlink.mavlink_commands import CommandIn, DuplicateFilter, decode_setpoint, run_vehicle_command, set_mode
from sitl.mavlink.mavlink_link import COMPONENT_ID, PortInUseError, UdpLink
from sitl.types import AutopilotPort, CommandReply, CommandResult, SimEvent, Telemetry

log = logging.getLogger(__name__)

__all__ = ["LocalPorts", "MavlinkFace", "PortInUseError"]

MAX_DATAGRAMS_PER_POLL = 2000
STATUSTEXT_LEN = 50
# Events of the port that a pilot is told about (STATUSTEXT), with PX4-like severities.
EVENT_SEVERITY = {
    "failsafe": mavlink.MAV_SEVERITY_CRITICAL,
    "battery": mavlink.MAV_SEVERITY_WARNING,
    "collision": mavlink.MAV_SEVERITY_ALERT,
    "geofence": mavlink.MAV_SEVERITY_CRITICAL,
}
_MESSAGE_COMMANDS = (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                     mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
                     mavlink.MAV_CMD_GET_HOME_POSITION)


@dataclass(frozen=True)
class LocalPorts:
    offboard: int
    gcs: int


class MavlinkFace:
    """PX4-SITL-like MAVLink endpoint for ``port``; see the module docstring.

    ``clock`` (optional) gives simulation seconds when ``poll``/``send_due`` get no
    ``now_s``. Events taken from ``port.pop_events()`` are told as STATUSTEXT and
    handed on by :meth:`pop_events`, so the owner still logs them.
    """

    def __init__(self, port: AutopilotPort, cfg: MavlinkConfig, clock: Callable[[], float] | None = None,
                 origin: streams.GeoOrigin | None = None):
        self.port = port
        self.cfg = cfg
        self.origin = streams.GeoOrigin() if origin is None else origin  # PX4 SITL's home by default
        self._clock = clock
        try:
            host = socket.gethostbyname(cfg.host)
        except OSError as exc:
            raise ConfigError("MavlinkConfig", "mavlink.host", f"cannot resolve {cfg.host!r}: {exc}") from None
        self._links: list[UdpLink] = []
        try:
            self._links.append(UdpLink("offboard", cfg.offboard_local_port, "mavlink.offboard_local_port",
                                     (host, cfg.offboard_port), streams.OFFBOARD_RATES_HZ, cfg.system_id))
            self._links.append(UdpLink("gcs", cfg.gcs_local_port, "mavlink.gcs_local_port",
                                     (host, cfg.gcs_port), streams.GCS_RATES_HZ, cfg.system_id))
        except OSError:
            self.close()
            raise
        self.local_ports = LocalPorts(self._links[0].local_port, self._links[1].local_port)
        self._dupes = DuplicateFilter()
        self._shown_state = None  # (armed, mode) of the last heartbeat
        self._events: list[SimEvent] = []
        self._text_id = 0
        self.setpoints_received = 0

    # --- the owner's loop ------------------------------------------------------------------

    def poll(self, now_s: float | None = None) -> int:
        """Read and handle every waiting datagram; returns the number of messages handled."""
        now_s = self._now(now_s)
        handled = 0
        for link in self._links:
            messages, newcomers = link.receive(MAX_DATAGRAMS_PER_POLL)
            if newcomers:  # a heartbeat at once: discovery need not wait for the next 1 Hz beat
                link.send(streams.heartbeat(link.mav, self.port.telemetry()), newcomers)
            for msg, addr in messages:
                self._handle(link, addr, msg, now_s)
                handled += 1
        return handled

    def send_due(self, now_s: float | None = None) -> int:
        """Send the telemetry whose period has elapsed (and an extra heartbeat on a state change)."""
        now_s = self._now(now_s)
        self._tell_events(now_s)
        tel = self.port.telemetry()
        sent = self._announce_state(now_s, tel)
        for link in self._links:
            for msg_id in link.schedule.due(now_s):
                msg = streams.encode(msg_id, link.mav, tel, now_s, self.origin, self.cfg.system_id)
                for m in (() if msg is None else msg if isinstance(msg, list) else (msg,)):
                    link.send(m)
                    sent += 1
                if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    self._shown_state = streams.mode_state(tel)
        return sent

    def wait(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for a datagram (for real-time loops); True if one is waiting."""
        ready, _, _ = select.select([link.sock for link in self._links], [], [], max(0.0, timeout_s))
        return bool(ready)

    def pop_events(self) -> list[SimEvent]:
        """The port's events this face has consumed since the last call."""
        out, self._events = self._events, []
        return out

    def close(self) -> None:
        for link in self._links:
            link.close()
        self._links = []

    def __enter__(self) -> "MavlinkFace":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- incoming ----------------------------------------------------------------------------

    def _now(self, now_s: float | None) -> float:
        if now_s is not None:
            return float(now_s)
        if self._clock is None:
            raise TypeError("MavlinkFace: pass now_s (simulation seconds) or give the face a clock")
        return float(self._clock())

    def _for_us(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        comp = getattr(msg, "target_component", 0)
        return target in (0, self.cfg.system_id) and comp in (0, COMPONENT_ID)

    def _handle(self, link: UdpLink, addr, msg, now_s: float) -> None:
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None or not self._for_us(msg):
            return
        try:
            handler(self, link, addr, msg, now_s)
        except Exception:  # one malformed message must never take the vehicle's link down
            log.exception("MAVLink %s from %s could not be handled; ignored", kind, addr)

    def _on_command_long(self, link, addr, msg, now_s):
        self._on_command(link, addr, CommandIn.from_long(msg), now_s)

    def _on_command_int(self, link, addr, msg, now_s):
        self._on_command(link, addr, CommandIn.from_int(msg), now_s)

    def _on_command(self, link: UdpLink, addr, cmd: CommandIn, now_s: float) -> None:
        cached = None
        if cmd.command in _MESSAGE_COMMANDS:  # idempotent: answer every copy in full
            reply, extra = self._message_command(link, cmd, now_s)
        else:
            cached = self._dupes.cached(addr, cmd, now_s)
            reply = cached or self._vehicle_command(cmd, now_s)
            extra = []
            if cached is None:
                self._dupes.remember(addr, cmd, now_s, reply)
        ack = link.mav.command_ack_encode(cmd.command, int(reply.result), 0, 0, *cmd.source)
        link.send(ack, [addr])
        for m in extra:
            link.send(m, [addr])
        if cached is None:
            self._tell_rejection(reply)  # after the ack, as the answer matters more
        self._announce_state(now_s)

    def _vehicle_command(self, cmd: CommandIn, now_s: float) -> CommandReply:
        home_down_m = float(self.port.telemetry().home_position_m[2])
        reply = run_vehicle_command(self.port, cmd, now_s, self.origin.alt_amsl_m - home_down_m)
        return reply or CommandReply(CommandResult.UNSUPPORTED, f"command {cmd.command} unsupported")

    def _message_command(self, link: UdpLink, cmd: CommandIn, now_s: float):
        """511, 512, 519, 520, 410: streams and one-off messages of this link."""
        p = cmd.params
        if cmd.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            msg_id = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        elif cmd.command == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            msg_id = streams.PROTOCOL_VERSION_ID
        elif cmd.command == mavlink.MAV_CMD_GET_HOME_POSITION:  # deprecated (410), still sent by older GCSs
            msg_id = mavlink.MAVLINK_MSG_ID_HOME_POSITION
        else:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        unsupported = CommandReply(CommandResult.UNSUPPORTED, f"message {msg_id} not available")
        if cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if msg_id not in streams.ENCODERS and msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                return unsupported, []
            link.schedule.set_interval(msg_id, p[1] if math.isfinite(p[1]) else 0.0)
            return CommandReply(CommandResult.ACCEPTED), []
        msg = streams.encode(msg_id, link.mav, self.port.telemetry(), now_s, self.origin, self.cfg.system_id)
        if msg is None:
            return unsupported, []
        return CommandReply(CommandResult.ACCEPTED), msg if isinstance(msg, list) else [msg]

    def _on_set_mode(self, link, addr, msg, now_s):
        """Legacy SET_MODE; PX4 turns it into DO_SET_MODE and acks that command."""
        cm = int(msg.custom_mode)
        reply = set_mode(self.port, now_s, int(msg.base_mode), (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
        link.send(link.mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, int(reply.result), 0, 0,
                                              msg.get_srcSystem(), msg.get_srcComponent()), [addr])
        self._tell_rejection(reply)
        self._announce_state(now_s)

    def _on_heartbeat(self, link, addr, msg, now_s):
        """A ground station's or companion's heartbeat keeps the autopilot's data link alive (COM_DL_LOSS_T)."""
        beat = getattr(self.port, "heartbeat", None)  # a port without a data-link failsafe ignores them
        if beat is not None:
            beat(now_s)

    def _on_setpoint(self, link, addr, msg, now_s):
        try:
            sp = decode_setpoint(msg, self.port.telemetry())
        except ValueError as exc:
            log.warning("%s", exc)
            return
        if sp is not None:
            self.setpoints_received += 1
            self.port.offboard_setpoint(now_s, sp)

    def _param_value(self, link, name: str, index: int | None = None):
        names = self.port.param_names()
        value = self.port.get_param(name)
        if value is None:
            return None
        idx = names.index(name) if index is None and name in names else (index if index is not None else -1)
        return link.mav.param_value_encode(name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32,
                                           len(names), idx)

    def _on_param_request_list(self, link, addr, msg, now_s):
        for i, name in enumerate(self.port.param_names()):
            pv = self._param_value(link, name, i)
            if pv is not None:
                link.send(pv, [addr])

    def _on_param_request_read(self, link, addr, msg, now_s):
        names = self.port.param_names()
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else None
        else:
            name = _param_name(msg.param_id)
        pv = None if name is None else self._param_value(link, name)
        if pv is None:
            log.info("PARAM_REQUEST_READ: no parameter %r / index %d", msg.param_id, msg.param_index)
            return
        link.send(pv, [addr])

    def _on_param_set(self, link, addr, msg, now_s):
        name = _param_name(msg.param_id)
        if self.port.get_param(name) is None:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
            return
        ok = math.isfinite(msg.param_value) and self.port.set_param(name, float(msg.param_value))
        link.send(self._param_value(link, name), [addr])  # the value now held, changed or not
        if not ok:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"parameter {name}: {msg.param_value:g} rejected")

    def _on_ping(self, link, addr, msg, now_s):
        if msg.target_system == 0 and msg.target_component == 0:  # a request: answer it to the sender
            link.send(link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
                      [addr])

    def _on_timesync(self, link, addr, msg, now_s):
        if msg.tc1 == 0:  # a request: answer with our clock (ns of simulation time)
            link.send(link.mav.timesync_encode(int(now_s * 1e9), msg.ts1), [addr])

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "TIMESYNC": _on_timesync,
        "PING": _on_ping,
    }

    # --- outgoing ----------------------------------------------------------------------------

    def _announce_state(self, now_s: float, tel: Telemetry | None = None) -> int:
        """An extra HEARTBEAT on every link when armed state or mode changed (MAVSDK lags otherwise)."""
        tel = self.port.telemetry() if tel is None else tel
        state = streams.mode_state(tel)
        if self._shown_state is None or state == self._shown_state:
            return 0
        self._shown_state = state
        for link in self._links:
            link.send(streams.heartbeat(link.mav, tel))
            link.schedule.restart(mavlink.MAVLINK_MSG_ID_HEARTBEAT, now_s)
        return len(self._links)

    def _tell_rejection(self, reply: CommandReply) -> None:
        """PX4 explains a refused command in a STATUSTEXT; unsupported ones only get the ack."""
        if reply.result not in (CommandResult.ACCEPTED, CommandResult.IN_PROGRESS, CommandResult.UNSUPPORTED):
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, reply.reason or f"command {reply.result.name}")

    def _tell_events(self, now_s: float) -> None:
        for ev in self.port.pop_events():
            self._events.append(ev)
            severity = EVENT_SEVERITY.get(ev.kind)
            if severity is not None:
                self._statustext(severity, _event_text(ev))

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link; longer than 50 characters -> chunks sharing an id (MAVLink 2)."""
        data = text.encode("ascii", "replace")
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)] or [b""]
        if len(chunks) > 1 and len(chunks[-1]) == STATUSTEXT_LEN:
            chunks.append(b"")  # the receiver joins chunks until one is shorter than 50
        self._text_id = self._text_id % 65535 + 1
        text_id = 0 if len(chunks) == 1 else self._text_id
        for link in self._links:
            for seq, chunk in enumerate(chunks):
                link.send(link.mav.statustext_encode(severity, chunk, text_id, seq))
        log.info("STATUSTEXT %d: %s", severity, text)


def _param_name(param_id) -> str:
    name = param_id.decode("ascii", "replace") if isinstance(param_id, bytes) else str(param_id)
    return name.split("\x00", 1)[0]


def _event_text(ev: SimEvent) -> str:
    msg = ev.detail.get("message") or ev.detail.get("reason")
    if msg is None:
        msg = ", ".join(f"{k}={v}" for k, v in ev.detail.items()) or ev.kind
    return f"{ev.kind.capitalize()}: {msg}"
