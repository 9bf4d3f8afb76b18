"""Start and stop one real PX4 SITL (SIH quadrotor, no Gazebo) from its build's ``run`` script.

:class:`Px4Sitl` starts one PX4 instance into a workdir (``run --workdir DIR --wait S`` returns once
PX4 says "Ready for takeoff"; DIR gets px4.log, px4.pid, parameters and logs), and :meth:`Px4Sitl.stop`
always ends it and its process group (``run`` starts PX4 under ``setsid``): SIGTERM, then SIGKILL.
PX4's ports are fixed (sitl/autopilot/autopilot_builds.py): :meth:`Px4Sitl.start` refuses to start while any
of them is taken, naming the port, rather than mix two vehicles.

Each start sets :data:`SIH_ESTIMATOR_PARAMS` (``PX4_PARAM_<name>`` in PX4's environment, which its
rcS applies at boot; a ``PX4_PARAM_<name>`` already in the caller's environment wins): PX4's EKF2
defaults are tuned for a real IMU, SIH simulates a much noisier one, and with the defaults the
simulated drone wanders at ~0.3 m/s while EKF2 believes it hovers (docs/autopilots.md).

A build copied without its symlinks (this machine's shared folder) has its ``bin/px4-<module>`` stubs
turned into 3-byte text files: :func:`runnable_folder` then runs it from a repaired copy beside the
workdir (``<workdir>-build``). Used by ``mavinspect autopilot start px4-sih`` (app/cli/autopilot_cmd.py)
and the tests (tests/px4_sitl.py).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from sitl.autopilot.autopilot_builds import (GCS_PORT, OFFBOARD_PORT, PX4_LOCAL_PORTS, process_alive, read_pid, terminate,
                              udp_ports_still_taken)

READY_WAIT_S = 60

# SIH's in-flight IMU (simulator_sih/sih.cpp, reconstruct_sensors_signals, in the 2026-03 build) adds
# white noise of 0.5/1.7/1.4 m/s^2 and 0.14/0.07/0.03 rad/s per axis at 250 Hz, where EKF2's defaults
# assume 0.35 m/s^2 and 0.015 rad/s: EKF2 then trusts its IMU prediction over the GPS velocity (its
# velocity variance ~0.01 against the GPS's 0.16), its tilt wanders 1-2.5 deg and its yaw 10-20 deg off
# the truth, and the drone drifts at 0.26/0.34 m/s rms (N/E, 1 s averages) under a zero velocity
# setpoint while EKF2 reads 0.08. Process noise matched to SIH's (0.63 x the 250 Hz sigma for EKF2's
# 100 Hz prediction, rounded up): 0.05/0.06-0.08 m/s, tilt 0.3-0.6 deg, yaw 0.7-2.9 deg
# (`python -m sitl.autopilot.px4_hover_probe [--px4-defaults]`, docs/autopilots.md). SITL only: a real
# drone keeps its own tuning.
SIH_ESTIMATOR_PARAMS = {"EKF2_ACC_NOISE": 1.2, "EKF2_GYR_NOISE": 0.15}
STOP_WAIT_S = 5.0
# a PX4 just stopped can hold its ports a moment longer on a loaded machine (CI, two test workers)
PORTS_FREE_WAIT_S = 10.0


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
    out = Path(scratch)
    if out.is_dir() and not out.is_symlink():
        shutil.rmtree(out)  # a previous start's copy (ours: always the workdir's "-build" sibling)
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

    def __init__(self, folder: Path, workdir: Path, params: dict[str, float] | None = None):
        self.folder, self.workdir = Path(folder), Path(workdir)
        self.params = dict(SIH_ESTIMATOR_PARAMS if params is None else params)
        self.pid: int | None = None
        self.log_path = self.workdir / "px4.log"

    def start(self, wait_s: int = READY_WAIT_S) -> "Px4Sitl":
        taken = udp_ports_still_taken((OFFBOARD_PORT, GCS_PORT, *PX4_LOCAL_PORTS), PORTS_FREE_WAIT_S)
        if taken:
            raise RuntimeError(f"PX4 SITL not started: UDP port(s) {taken} already in use (another PX4 or "
                               "MAVLink client runs on this machine; one autopilot at a time on these ports)")
        self.workdir.mkdir(parents=True, exist_ok=True)
        folder = runnable_folder(self.folder, self.workdir.with_name(self.workdir.name + "-build"))
        try:
            done = subprocess.run([str(folder / "run"), "--workdir", str(self.workdir), "--wait", str(wait_s)],
                                  capture_output=True, text=True, timeout=wait_s + 30, env=self.environment())
        finally:
            self.pid = read_pid(self.workdir / "px4.pid")
        if done.returncode != 0:
            self.stop()
            raise RuntimeError(f"PX4 SITL did not become ready (run exited {done.returncode}): "
                               f"{done.stderr.strip()}\n--- px4.log ---\n{self.log_tail()}")
        return self

    def environment(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """``base`` (default: this process's environment) with ``PX4_PARAM_<name>`` for each of
        :attr:`params` that ``base`` does not already set."""
        env = dict(os.environ if base is None else base)
        for name, value in self.params.items():
            env.setdefault(f"PX4_PARAM_{name}", repr(float(value)))
        return env

    def alive(self) -> bool:
        return process_alive(self.pid)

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
        if self.pid is None:
            self.pid = read_pid(self.workdir / "px4.pid")  # interrupted before start() read it
        if self.pid is None or not self._is_ours():
            return
        terminate(self.pid, self.alive, STOP_WAIT_S, group=True)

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
