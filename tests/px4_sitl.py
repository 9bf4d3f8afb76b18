"""A real PX4 SITL (SIH quadrotor, no Gazebo) for the tests, found through ``MAVINSPECT_PX4_SITL``.

``MAVINSPECT_PX4_SITL`` names a folder holding PX4's ``run`` script (this machine:
``../shared/autopilots/px4-sih``; a relative path is taken from the repository root). Without it,
or without ``run`` in it, :func:`px4_or_skip` skips the test and says how to fly the real one.

Starting and stopping one PX4 (``Px4Sitl``, the repair of a build copy's broken ``bin/px4-*`` stubs,
the port checks) is sitl/autopilot/px4_build.py, shared with ``mavinspect autopilot start px4-sih``; this file
adds what only the tests need: the skip, one PX4 per test module (``Px4Session``) and a relay that
cuts the offboard setpoints on the wire.

PX4's lockstep SIH runs at 0.6-1.0x the wall clock on a busy machine: tests built on it assert
behaviour (directions, modes, landed, disarmed) with generous timeouts, never speed.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from sitl.autopilot.autopilot_builds import BUILDS, GCS_PORT, OFFBOARD_PORT, locate  # noqa: F401 (GCS_PORT: for the tests)
from sitl.autopilot.px4_build import Px4Sitl

PX4_PARAM_PORT = 18570  # PX4 instance 0 answers whoever writes to it (shared/autopilots/px4-sih/README.md)

ENV_VAR = BUILDS["px4-sih"].env_var
SKIP_HINT = BUILDS["px4-sih"].skip_hint()


def px4_sitl_dir() -> tuple[Path | None, str]:
    """(the PX4 SITL folder, "") when ``MAVINSPECT_PX4_SITL`` names one with ``run``; else (None, why not)."""
    return locate("px4-sih", use_default=False)


def px4_or_skip() -> Path:
    """The PX4 SITL folder, or skip the calling test with the reason."""
    folder, why = px4_sitl_dir()
    if folder is None:
        pytest.skip(why)
    return folder


class Px4Session:
    """The PX4 SITL of one test module, one running at a time (they share their ports).

    ``shared()`` starts it on first use and hands the same running instance to every later caller
    (its state is whatever the previous test left: landed or flying); ``fresh()`` stops it and
    starts a new one, for a test that needs a clean start (on the ground, at the origin).
    ``close()`` stops whatever runs. A PX4 that died under a test is an error, not restarted.
    """

    def __init__(self, folder: Path, new_workdir):
        self.folder, self._new_workdir = Path(folder), new_workdir  # new_workdir() -> an empty tmp folder
        self.current: Px4Sitl | None = None
        self.starts = 0

    def shared(self) -> Px4Sitl:
        if self.current is None:
            return self._start()
        if not self.current.alive():
            raise RuntimeError(f"PX4 SITL (pid {self.current.pid}) died:\n{self.current.log_tail()}")
        return self.current

    def fresh(self) -> Px4Sitl:
        self.close()
        return self._start()

    def _start(self) -> Px4Sitl:
        px4 = Px4Sitl(self.folder, self._new_workdir())
        self.current = px4  # before start(): a half-started PX4 is stopped by close() too
        px4.start()
        self.starts += 1
        return px4

    def close(self) -> None:
        px4, self.current = self.current, None
        if px4 is not None:
            px4.stop()


def read_px4_params(names, timeout_s: float = 15.0, port: int = PX4_PARAM_PORT) -> dict[str, float]:
    """The running PX4's values of ``names`` (PARAM_REQUEST_READ on its local port, pymavlink), each
    asked again every second until answered; a name PX4 never answers is missing from the result."""
    from pymavlink import mavutil

    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=251)
    values: dict[str, float] = {}
    deadline, next_ask = time.monotonic() + timeout_s, 0.0
    try:
        while time.monotonic() < deadline and len(values) < len(names):
            if time.monotonic() >= next_ask:
                for name in names:
                    if name not in values:
                        mav.mav.param_request_read_send(1, 1, name.encode(), -1)
                next_ask = time.monotonic() + 1.0
            msg = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
                if name in names:
                    values[name] = float(msg.param_value)
    finally:
        mav.close()
    return values


# --- a UDP relay that can cut the offboard setpoints ---------------------------------------------

MSG_SET_POSITION_TARGET_LOCAL_NED = 84


def mavlink_frames(datagram: bytes) -> list[tuple[int | None, bytes]]:
    """Split one UDP datagram into (message id, frame bytes); a tail that parses as neither MAVLink 1
    nor 2 comes back whole with id None (passed on as is)."""
    out, i = [], 0
    while i < len(datagram):
        magic = datagram[i]
        if magic == 0xFD and i + 10 <= len(datagram):
            length, incompat = datagram[i + 1], datagram[i + 2]
            size = 12 + length + (13 if incompat & 0x01 else 0)
            msg_id = int.from_bytes(datagram[i + 7:i + 10], "little")
        elif magic == 0xFE and i + 6 <= len(datagram):
            size, msg_id = 8 + datagram[i + 1], datagram[i + 5]
        else:
            out.append((None, datagram[i:]))
            break
        out.append((msg_id, datagram[i:i + size]))
        i += size
    return out


class SetpointCutRelay:
    """Sits on PX4's offboard port (UDP 14540) and relays both ways to a MAVSDK client on
    ``client_url``; ``cut = True`` drops every SET_POSITION_TARGET_LOCAL_NED on its way to PX4
    (counted in ``dropped``) and passes everything else (heartbeats, commands, telemetry).

    MAVSDK re-sends the last setpoint by itself until ``offboard.stop()``, so a client alone cannot
    make its setpoints stop while it stays in offboard: this is the link that stops delivering them.
    """

    def __init__(self, listen_port: int = OFFBOARD_PORT):
        import threading

        self.ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap.bind(("0.0.0.0", listen_port))
        self.cl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cl.bind(("127.0.0.1", 0))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.client_port = s.getsockname()[1]
        self.client_url = f"udpin://127.0.0.1:{self.client_port}"
        self.cut = False
        self.dropped = self.passed_setpoints = 0
        self._px4_addr = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.ap, self.cl], [], [], 0.1)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.ap:
                    self._px4_addr = addr
                    self.cl.sendto(data, ("127.0.0.1", self.client_port))
                elif self._px4_addr is not None:
                    kept = []
                    for msg_id, frame in mavlink_frames(data):
                        if msg_id == MSG_SET_POSITION_TARGET_LOCAL_NED:
                            if self.cut:
                                self.dropped += 1
                                continue
                            self.passed_setpoints += 1
                        kept.append(frame)
                    if kept:
                        self.ap.sendto(b"".join(kept), self._px4_addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.ap.close()
        self.cl.close()
