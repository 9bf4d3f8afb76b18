"""A real PX4 SITL (SIH quadrotor, no Gazebo) for the tests, found through ``MAVINSPECT_PX4_SITL``.

``MAVINSPECT_PX4_SITL`` names a folder holding PX4's ``run`` script (this machine:
``../shared/autopilots/px4-sih``; a relative path is taken from the repository root). Without it,
or without ``run`` in it, :func:`px4_or_skip` skips the test and says how to fly the real one.

:class:`Px4Sitl` starts one PX4 instance into a temporary workdir (``run --workdir DIR --wait S``
returns once PX4 says "Ready for takeoff"), and :meth:`Px4Sitl.stop` always ends it and its process
group (``run`` starts PX4 under ``setsid``): SIGTERM, then SIGKILL. PX4's own ports are fixed
(offboard link to 127.0.0.1:14540, ground-station link to 127.0.0.1:14550, local 14580 and 18570):
a second PX4 or another client already on them would mix two vehicles, so :meth:`Px4Sitl.start`
refuses to start while any of them is taken, naming the port.

PX4's lockstep SIH runs at 0.6-1.0x the wall clock on a busy machine: tests built on it assert
behaviour (directions, modes, landed, disarmed) with generous timeouts, never speed.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

ENV_VAR = "MAVINSPECT_PX4_SITL"
ROOT = Path(__file__).resolve().parent.parent
SKIP_HINT = (f"set {ENV_VAR}=DIR (a PX4 SIH build with its `run` script, here ../shared/autopilots/px4-sih) "
             "to fly the real PX4 SITL")

OFFBOARD_PORT = 14540  # PX4 sends its offboard/API link here (MAVSDK: udpin://0.0.0.0:14540)
GCS_PORT = 14550  # and its ground-station link here (`mavinspect sim follow --mavlink udpin:0.0.0.0:14550`)
PX4_LOCAL_PORTS = (14580, 18570)  # what PX4 instance 0 binds itself
READY_WAIT_S = 60
STOP_WAIT_S = 5.0


def px4_sitl_dir() -> tuple[Path | None, str]:
    """(the PX4 SITL folder, "") when ``MAVINSPECT_PX4_SITL`` names one with ``run``; else (None, why not)."""
    value = os.environ.get(ENV_VAR, "").strip()
    if not value:
        return None, f"{ENV_VAR} is not set: {SKIP_HINT}"
    folder = Path(value).expanduser()
    if not folder.is_absolute():
        folder = ROOT / folder
    run = folder / "run"
    if not (run.is_file() and os.access(run, os.X_OK)):
        return None, f"{ENV_VAR}={value}: no executable `run` in {folder}: {SKIP_HINT}"
    return folder.resolve(), ""


def px4_or_skip() -> Path:
    """The PX4 SITL folder, or skip the calling test with the reason."""
    folder, why = px4_sitl_dir()
    if folder is None:
        pytest.skip(why)
    return folder


def udp_port_taken(port: int) -> bool:
    """True when something on this machine already holds UDP ``port`` (any address)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


def module_stubs_broken(folder: Path) -> bool:
    """True when ``bin/px4-<module>`` are not runnable: PX4's build makes them symlinks to ``px4``, and a
    copy that does not keep symlinks (this machine's shared/ folder) leaves 3-byte text files "px4"."""
    stubs = [p for p in (folder / "bin").glob("px4-*") if p.name != "px4-alias.sh"]
    return any(not (p.is_symlink() or os.access(p, os.X_OK)) for p in stubs)


def runnable_folder(folder: Path, scratch: Path) -> Path:
    """``folder`` itself when its module stubs work; else a copy in ``scratch`` that PX4 can run from:
    ``run`` and ``etc`` linked, ``bin/px4`` copied (PX4 puts the directory of its real binary on PATH),
    ``bin/px4-<module>`` made the symlinks to ``px4`` they were."""
    if not module_stubs_broken(folder):
        return folder
    import shutil

    out = Path(scratch)
    bin_dir = out / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    (out / "run").symlink_to(folder / "run")  # ``run`` finds bin/ and etc/ beside the path it was called by
    (out / "etc").symlink_to(folder / "etc")
    shutil.copy2(folder / "bin" / "px4", bin_dir / "px4")
    os.chmod(bin_dir / "px4", 0o755)
    for stub in (folder / "bin").glob("px4-*"):
        target = bin_dir / stub.name
        if stub.name == "px4-alias.sh":
            target.symlink_to(stub)
        else:
            target.symlink_to("px4")
    return out


class Px4Sitl:
    """One PX4 SITL instance (``run`` in ``folder``) in ``workdir``; ``stop()`` always kills it."""

    def __init__(self, folder: Path, workdir: Path):
        self.folder, self.workdir = Path(folder), Path(workdir)
        self.pid: int | None = None
        self.log_path = self.workdir / "px4.log"

    def start(self, wait_s: int = READY_WAIT_S) -> "Px4Sitl":
        taken = [p for p in (OFFBOARD_PORT, GCS_PORT, *PX4_LOCAL_PORTS) if udp_port_taken(p)]
        if taken:
            raise RuntimeError(f"PX4 SITL not started: UDP port(s) {taken} already in use (another PX4 or "
                               "MAVLink client runs on this machine; one autopilot at a time on these ports)")
        self.workdir.mkdir(parents=True, exist_ok=True)
        folder = runnable_folder(self.folder, self.workdir.with_name(self.workdir.name + "-build"))
        try:
            done = subprocess.run([str(folder / "run"), "--workdir", str(self.workdir), "--wait", str(wait_s)],
                                  capture_output=True, text=True, timeout=wait_s + 30)
        finally:
            pid_file = self.workdir / "px4.pid"
            if pid_file.is_file():
                self.pid = int(pid_file.read_text().split()[0])
        if done.returncode != 0:
            self.stop()
            raise RuntimeError(f"PX4 SITL did not become ready (run exited {done.returncode}): "
                               f"{done.stderr.strip()}\n--- px4.log ---\n{self.log_tail()}")
        return self

    def alive(self) -> bool:
        if self.pid is None:
            return False
        try:
            with open(f"/proc/{self.pid}/stat") as fh:
                state = fh.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        return state != "Z"

    def _is_ours(self) -> bool:
        """The pid is still our PX4 (not a reused pid): its command line names our bin/px4 and workdir."""
        try:
            cmdline = Path(f"/proc/{self.pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return False
        args = [a.decode(errors="replace") for a in cmdline]
        return bool(args) and args[0].endswith("bin/px4") and str(self.workdir) in args

    def stop(self) -> None:
        """SIGTERM PX4's process group (``run`` made PX4 its leader), then SIGKILL if it lingers."""
        if self.pid is None or not self._is_ours():
            return
        for sig, wait_s in ((signal.SIGTERM, STOP_WAIT_S), (signal.SIGKILL, STOP_WAIT_S)):
            try:
                if os.getpgid(self.pid) == self.pid:
                    os.killpg(self.pid, sig)
                else:
                    os.kill(self.pid, sig)
            except ProcessLookupError:
                return
            end = time.monotonic() + wait_s
            while time.monotonic() < end and self.alive():
                time.sleep(0.1)
            if not self.alive():
                return

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no px4.log)"

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""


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
