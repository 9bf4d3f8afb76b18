"""A real ArduCopter SITL for the tests, found through ``MAVINSPECT_ARDUPILOT_SITL``.

``MAVINSPECT_ARDUPILOT_SITL`` names a folder holding ArduPilot's ``run`` script, ``bin/arducopter`` and
``params/`` (this machine: ``../shared/autopilots/ardupilot-sitl``; a relative path is taken from the
repository root). Without it, or without ``run`` in it, :func:`ardupilot_or_skip` skips the test and
says how to fly the real one.

:class:`ArduPilotSitl` starts one ArduCopter into a temporary workdir (``run --workdir DIR --wait S``
returns once pre-arm checks pass, GPS has a 3D fix and the EKF an absolute position: ~40 s) and
:meth:`ArduPilotSitl.stop` always ends it (SIGTERM, then SIGKILL, by its pid; its supervisor shell exits
with it). The tests' ArduPilot differs from the shared build's defaults only in parameters, given as
``extra_params`` lines: ``run`` is called from a scratch folder (``run``, ``bin`` and ``wait_ready.py``
linked to the build's, ``params/`` copied, the lines appended to ``sitl.parm``), since the shared
folder is read-only. The shared build's files are real files, not the symlinks-turned-text of the
shared PX4 copy (tests/px4_sitl.py), so nothing else needs repairing.

Ports: ArduPilot sends its API link to 127.0.0.1:14540 and its ground-station link to 14550, as PX4 does,
and 14555 to ``run``'s readiness check. :meth:`ArduPilotSitl.start` waits (up to ``port_wait_s``) while
anything holds those, or PX4 instance 0's own 14580/18570 (a PX4 running sends to the same 14540), and
then holds 14580 and 18570 itself while ArduPilot runs: a PX4 started meanwhile (tests/px4_sitl.py checks
them) refuses to start instead of mixing two vehicles on one port.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ENV_VAR = "MAVINSPECT_ARDUPILOT_SITL"
ROOT = Path(__file__).resolve().parent.parent
SKIP_HINT = (f"set {ENV_VAR}=DIR (an ArduCopter SITL build with its `run` script, here "
             "../shared/autopilots/ardupilot-sitl) to fly the real ArduPilot SITL")

OFFBOARD_PORT = 14540  # ArduPilot's SERIAL0 (MAVSDK: udpin://0.0.0.0:14540)
GCS_PORT = 14550  # SERIAL1 (`mavinspect sim follow --mavlink udpin:0.0.0.0:14550`)
READY_PORT = 14555  # SERIAL2: `run --wait`'s readiness check
PX4_LOCAL_PORTS = (14580, 18570)  # what a PX4 instance 0 binds (tests/px4_sitl.py)
READY_WAIT_S = 120
PORT_WAIT_S = 180.0
STOP_WAIT_S = 5.0


def ardupilot_sitl_dir() -> tuple[Path | None, str]:
    """(the ArduPilot SITL folder, "") when ``MAVINSPECT_ARDUPILOT_SITL`` names one with ``run``; else (None, why)."""
    value = os.environ.get(ENV_VAR, "").strip()
    if not value:
        return None, f"{ENV_VAR} is not set: {SKIP_HINT}"
    folder = Path(value).expanduser()
    if not folder.is_absolute():
        folder = ROOT / folder
    run = folder / "run"
    if not (run.is_file() and os.access(run, os.X_OK)):
        return None, f"{ENV_VAR}={value}: no executable `run` in {folder}: {SKIP_HINT}"
    binary = folder / "bin" / "arducopter"
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        return None, f"{ENV_VAR}={value}: no executable bin/arducopter in {folder}: {SKIP_HINT}"
    return folder.resolve(), ""


def ardupilot_or_skip() -> Path:
    """The ArduPilot SITL folder, or skip the calling test with the reason."""
    folder, why = ardupilot_sitl_dir()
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


def taken_ports() -> list[int]:
    return [p for p in (OFFBOARD_PORT, GCS_PORT, READY_PORT, *PX4_LOCAL_PORTS) if udp_port_taken(p)]


def scratch_folder(folder: Path, scratch: Path, extra_params: tuple[str, ...]) -> Path:
    """A folder ``run`` works from with ``extra_params`` appended to ``params/sitl.parm`` (``run`` finds
    ``bin/``, ``params/`` and ``wait_ready.py`` beside the path it was called by)."""
    scratch.mkdir(parents=True, exist_ok=True)
    for name in ("run", "bin", "wait_ready.py"):
        (scratch / name).symlink_to(folder / name)
    params = scratch / "params"
    params.mkdir()
    for parm in (folder / "params").iterdir():
        shutil.copyfile(parm, params / parm.name)
    if extra_params:
        with open(params / "sitl.parm", "a") as fh:
            fh.write("\n# added by tests/ardupilot_sitl.py\n" + "\n".join(extra_params) + "\n")
    return scratch


class ArduPilotSitl:
    """One ArduCopter SITL (``run`` in ``folder``) in ``workdir``; ``stop()`` always kills it."""

    def __init__(self, folder: Path, workdir: Path, extra_params: tuple[str, ...] = (),
                 port_wait_s: float = PORT_WAIT_S):
        self.folder, self.workdir = Path(folder), Path(workdir)
        self.extra_params, self.port_wait_s = tuple(extra_params), port_wait_s
        self.pid: int | None = None
        self.log_path = self.workdir / "sitl.log"
        self._guards: list[socket.socket] = []

    def _wait_for_ports(self) -> None:
        end = time.monotonic() + self.port_wait_s
        while taken := taken_ports():
            if time.monotonic() > end:
                raise RuntimeError(f"ArduPilot SITL not started: UDP port(s) {taken} still in use after "
                                   f"{self.port_wait_s:g} s (a PX4, another ArduPilot or a MAVLink client runs on "
                                   "this machine; one autopilot at a time on these ports)")
            time.sleep(2.0)

    def _guard_px4_ports(self) -> None:
        for port in PX4_LOCAL_PORTS:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                s.close()
                continue
            self._guards.append(s)

    def start(self, wait_s: int = READY_WAIT_S) -> "ArduPilotSitl":
        self._wait_for_ports()
        self._guard_px4_ports()
        self.workdir.mkdir(parents=True, exist_ok=True)
        folder = scratch_folder(self.folder, self.workdir.with_name(self.workdir.name + "-build"),
                                self.extra_params)
        try:
            done = subprocess.run([str(folder / "run"), "--workdir", str(self.workdir), "--wait", str(wait_s)],
                                  capture_output=True, text=True, timeout=wait_s + 30,
                                  env=dict(os.environ, PYTHON=sys.executable))  # wait_ready.py needs pymavlink
        except subprocess.TimeoutExpired as exc:
            self._read_pid()
            self.stop()
            raise RuntimeError(f"ArduPilot SITL's run did not return in {wait_s + 30} s\n{self.log_tail()}") from exc
        self._read_pid()
        if done.returncode != 0:
            self.stop()
            raise RuntimeError(f"ArduPilot SITL did not become ready (run exited {done.returncode}): "
                               f"{done.stdout.strip()} {done.stderr.strip()}\n--- sitl.log ---\n{self.log_tail()}")
        return self

    def _read_pid(self) -> None:
        pid_file = self.workdir / "sitl.pid"
        if pid_file.is_file() and pid_file.read_text().strip():
            self.pid = int(pid_file.read_text().split()[0])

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
        """The pid is still our arducopter (not a reused pid): its command line names bin/arducopter, and its
        working directory is our workdir (``run`` starts it there)."""
        try:
            args = Path(f"/proc/{self.pid}/cmdline").read_bytes().split(b"\0")
            cwd = os.readlink(f"/proc/{self.pid}/cwd")
        except OSError:
            return False
        return bool(args) and args[0].decode(errors="replace").endswith("bin/arducopter") and \
            Path(cwd) == self.workdir.resolve()

    def stop(self) -> None:
        """SIGTERM our arducopter, then SIGKILL if it lingers; release the PX4 port guards."""
        try:
            if self.pid is not None and self._is_ours():
                for sig in (signal.SIGTERM, signal.SIGKILL):
                    try:
                        os.kill(self.pid, sig)
                    except ProcessLookupError:
                        break
                    end = time.monotonic() + STOP_WAIT_S
                    while time.monotonic() < end and self.alive():
                        time.sleep(0.1)
                    if not self.alive():
                        break
        finally:
            for s in self._guards:
                s.close()
            self._guards = []

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no sitl.log)"


class ArduPilotSession:
    """The ArduPilot SITL of one test module: ``shared()`` starts it on first use and hands the same
    running instance to every later caller (its state is whatever the previous test left); ``close()``
    stops it. An ArduPilot that died under a test is an error, not restarted."""

    def __init__(self, folder: Path, new_workdir, extra_params: tuple[str, ...] = ()):
        self.folder, self._new_workdir, self.extra_params = Path(folder), new_workdir, tuple(extra_params)
        self.current: ArduPilotSitl | None = None
        self.starts = 0

    def shared(self) -> ArduPilotSitl:
        if self.current is None:
            sitl = ArduPilotSitl(self.folder, self._new_workdir(), self.extra_params)
            self.current = sitl  # before start(): a half-started one is stopped by close() too
            sitl.start()
            self.starts += 1
        elif not self.current.alive():
            raise RuntimeError(f"ArduPilot SITL (pid {self.current.pid}) died:\n{self.current.log_tail()}")
        return self.current

    def close(self) -> None:
        sitl, self.current = self.current, None
        if sitl is not None:
            sitl.stop()
