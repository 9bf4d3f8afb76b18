"""Start and stop one real ArduCopter SITL from its build's ``run`` script.

:class:`ArduPilotSitl` starts one ArduCopter into a workdir (``run --workdir DIR --wait S`` returns once
pre-arm checks pass, GPS has a 3D fix and the EKF an absolute position: ~40 s; DIR gets sitl.log and
sitl.pid) and :meth:`ArduPilotSitl.stop` always ends it (SIGTERM, then SIGKILL, by its pid; its
supervisor shell exits with it). ``run`` is called from a scratch folder beside the workdir
(``<workdir>-build``: ``run``, ``bin`` and ``wait_ready.py`` linked to the build's, ``params/`` copied,
``extra_params`` lines appended to ``sitl.parm``), since the build's folder may be read-only.

Ports: ArduPilot sends its API link to 127.0.0.1:14540 and its ground-station link to 14550, as PX4
does, and 14555 to ``run``'s readiness check. :meth:`ArduPilotSitl.start` waits (up to ``port_wait_s``)
while anything holds those, or PX4 instance 0's own 14580/18570 (a PX4 running sends to the same
14540), and then holds 14580 and 18570 itself while ArduPilot runs: a PX4 started meanwhile
(sitl/autopilot/px4_build.py checks them) refuses to start instead of mixing two vehicles on one port. Used by
``mavinspect autopilot start ardupilot`` (app/cli/autopilot_cmd.py) and the tests (tests/ardupilot_sitl.py).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

from sitl.autopilot.autopilot_builds import (GCS_PORT, OFFBOARD_PORT, PX4_LOCAL_PORTS, process_alive, read_pid, terminate,
                              udp_ports_still_taken)

READY_PORT = 14555  # SERIAL2: `run --wait`'s readiness check
READY_WAIT_S = 120
PORT_WAIT_S = 180.0
STOP_WAIT_S = 5.0


ALL_PORTS = (OFFBOARD_PORT, GCS_PORT, READY_PORT, *PX4_LOCAL_PORTS)


def scratch_folder(folder: Path, scratch: Path, extra_params: tuple[str, ...]) -> Path:
    """A folder ``run`` works from with ``extra_params`` appended to ``params/sitl.parm`` (``run`` finds
    ``bin/``, ``params/`` and ``wait_ready.py`` beside the path it was called by)."""
    if scratch.is_dir() and not scratch.is_symlink():
        shutil.rmtree(scratch)  # a previous start's folder (ours: always the workdir's "-build" sibling)
    scratch.mkdir(parents=True)
    for name in ("run", "bin", "wait_ready.py"):
        (scratch / name).symlink_to(folder / name)
    params = scratch / "params"
    params.mkdir()
    for parm in (folder / "params").iterdir():
        shutil.copyfile(parm, params / parm.name)
    if extra_params:
        with open(params / "sitl.parm", "a") as fh:
            fh.write("\n# added by sitl/autopilot/ardupilot_build.py (extra_params)\n" + "\n".join(extra_params) + "\n")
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
        taken = udp_ports_still_taken(ALL_PORTS, self.port_wait_s, poll_s=2.0)
        if taken:
            raise RuntimeError(f"ArduPilot SITL not started: UDP port(s) {taken} still in use after "
                               f"{self.port_wait_s:g} s (a PX4, another ArduPilot or a MAVLink client runs on "
                               "this machine; one autopilot at a time on these ports)")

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
        pid = read_pid(self.workdir / "sitl.pid")
        if pid is not None:
            self.pid = pid

    def alive(self) -> bool:
        return process_alive(self.pid)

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
        if self.pid is None:
            self._read_pid()  # interrupted before start() read it
        try:
            if self.pid is not None and self._is_ours():
                terminate(self.pid, self.alive, STOP_WAIT_S)
        finally:
            for s in self._guards:
                s.close()
            self._guards = []

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no sitl.log)"
