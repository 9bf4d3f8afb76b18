"""One UDP endpoint of the MAVLink face: socket, MAVLink 2 codec, destinations, stream schedule.

Like a PX4 SITL ``mavlink`` instance in UDP mode: bound to a local port, it
sends to a default remote and to whoever wrote to it (up to ``MAX_PEERS``
remembered senders). Non-blocking; UDP drops are silent, as on the wire.
"""

from __future__ import annotations

import errno
import logging
import socket

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import mavlink_streams as streams

log = logging.getLogger(__name__)

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
MAX_PEERS = 4  # remembered senders per link, besides the default destination


class PortInUseError(OSError):
    """A local UDP port of the face is taken (another simulator or PX4 SITL running?)."""

    def __init__(self, port: int, key: str):
        super().__init__(errno.EADDRINUSE, f"UDP port {port} ({key}) is already in use")
        self.port = port
        self.key = key


class UdpLink:
    """One UDP socket with its codec, default destination, remembered senders and stream rates."""

    def __init__(self, name: str, local_port: int, key: str, dest: tuple[str, int],
                 rates_hz: dict[int, float], system_id: int):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("0.0.0.0", local_port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(local_port, key) from None
            raise
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.default_dest = dest
        self.peers: list[tuple[str, int]] = []
        self.heard_from: set[tuple[str, int]] = set()
        self.schedule = streams.StreamSchedule(rates_hz)

    def destinations(self) -> list[tuple[str, int]]:
        return [self.default_dest] + [p for p in self.peers if p != self.default_dest]

    def note_sender(self, addr: tuple[str, int]) -> bool:
        """Remember ``addr`` as a destination; True if it had not written before."""
        first = addr not in self.heard_from
        self.heard_from.add(addr)
        if addr != self.default_dest and addr not in self.peers:
            self.peers = (self.peers + [addr])[-MAX_PEERS:]
        return first

    def send(self, msg, addrs=None) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        for addr in self.destinations() if addrs is None else addrs:
            try:
                self.sock.sendto(buf, addr)
            except (BlockingIOError, ConnectionRefusedError):
                pass  # nobody listening there (yet), or a full buffer: UDP drops, as PX4's would
            except OSError as exc:
                log.debug("%s link: sendto %s failed: %s", self.name, addr, exc)

    def receive(self, limit: int) -> tuple[list[tuple[object, tuple[str, int]]], list[tuple[str, int]]]:
        """Decoded (message, sender) pairs, and the senders heard for the first time."""
        out, new = [], []
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
                continue
            if self.note_sender(addr):
                new.append(addr)
            for msg in self.mav.parse_buffer(data) or ():
                if msg.get_type() != "BAD_DATA":
                    out.append((msg, addr))
        return out, new

    def close(self) -> None:
        self.sock.close()
