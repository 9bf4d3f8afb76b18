"""Where the SITL builds of the real autopilots are, and what they share (ports, process checks).

Two builds are known (``BUILDS``): ``px4-sih`` (PX4 with its SIH quadrotor) and ``ardupilot``
(ArduCopter SITL). Each is a folder with a ``run`` script (``run --workdir DIR --wait S``; this
machine's are described in ../shared/autopilots/README.md). :func:`locate` finds one: the folder
its environment variable names (``MAVINSPECT_PX4_SITL``, ``MAVINSPECT_ARDUPILOT_SITL``; a relative
path counts from the repository root), else, when ``use_default``, ``../shared/autopilots/<folder>``
beside the repository. The tests pass ``use_default=False`` (they fly a real autopilot only when told
to); ``mavinspect autopilot start`` takes the default too.

Both autopilots send MAVLink to the same fixed UDP ports (``OFFBOARD_PORT`` for MAVSDK,
``GCS_PORT`` for a ground station such as ``sim follow``): one at a time on a machine.

Starting one: sitl/autopilot/px4_build.py (``Px4Sitl``, with the repair of PX4's module stubs in a copy that
lost its symlinks) and sitl/autopilot/ardupilot_build.py (``ArduPilotSitl``). This module uses only the stdlib.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository root

OFFBOARD_PORT = 14540  # both send their offboard/API link here (MAVSDK: udpin://0.0.0.0:14540)
GCS_PORT = 14550  # and their ground-station link here (`mavinspect sim follow --mavlink udpin:0.0.0.0:14550`)
PX4_LOCAL_PORTS = (14580, 18570)  # what PX4 instance 0 binds itself


@dataclass(frozen=True)
class AutopilotBuild:
    name: str  # as `mavinspect autopilot start NAME` spells it
    title: str
    a_build: str  # "a PX4 SIH build", for the hints
    env_var: str
    default_dir: str  # relative to the repository root
    executables: tuple[str, ...]  # inside the folder; all must be there and executable
    fly_config: str  # the shipped fly config for it, relative to the repository root
    how_to_build: str

    def skip_hint(self) -> str:
        return (f"set {self.env_var}=DIR ({self.a_build} with its `run` script, here {self.default_dir}) "
                f"to fly the real {self.title}")


BUILDS = {
    "px4-sih": AutopilotBuild(
        "px4-sih", "PX4 SITL", "a PX4 SIH build", "MAVINSPECT_PX4_SITL", "../shared/autopilots/px4-sih", ("run",),
        "config/fly/px4_sitl.yaml", "`make px4_sitl_default` in a PX4 checkout, run with PX4_SIM_MODEL=sihsim_quadx"),
    "ardupilot": AutopilotBuild(
        "ardupilot", "ArduPilot SITL", "an ArduCopter SITL build", "MAVINSPECT_ARDUPILOT_SITL",
        "../shared/autopilots/ardupilot-sitl", ("run", "bin/arducopter"), "config/fly/ardupilot_sitl.yaml",
        "`./waf configure --board sitl && ./waf copter` in an ArduPilot checkout"),
}


def locate(name: str, use_default: bool = True) -> tuple[Path | None, str]:
    """(the build's folder, "") when it is there; else (None, one line saying where it looked and what to set)."""
    build = BUILDS[name]
    value = os.environ.get(build.env_var, "").strip()
    if not value and not use_default:
        return None, f"{build.env_var} is not set: {build.skip_hint()}"
    source = f"{build.env_var}={value}" if value else f"the default {build.default_dir} ({build.env_var} is not set)"
    folder = Path(value or build.default_dir).expanduser()
    if not folder.is_absolute():
        folder = ROOT / folder
    for exe in build.executables:
        path = folder / exe
        if not (path.is_file() and os.access(path, os.X_OK)):
            if value or not use_default:
                return None, f"{source}: no executable {exe} in {folder}: {build.skip_hint()}"
            return None, (f"no {build.title} build at {folder.resolve()} (no executable {exe}; from {source}): set "
                          f"{build.env_var}=DIR to a build's folder (build one: {build.how_to_build})")
    return folder.resolve(), ""


def udp_port_taken(port: int) -> bool:
    """True when something on this machine already holds UDP ``port`` (any address)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


def udp_ports_still_taken(ports, wait_s: float, poll_s: float = 0.2) -> list[int]:
    """The ``ports`` still held after waiting up to ``wait_s`` for them to free ([]: all free), e.g. by an
    autopilot just stopped, which on a loaded machine can hold them a moment after it was told to go."""
    end = time.monotonic() + wait_s
    while (taken := [p for p in ports if udp_port_taken(p)]) and time.monotonic() < end:
        time.sleep(poll_s)
    return taken


def tcp_port_taken(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


def process_alive(pid: int | None) -> bool:
    """True while ``pid`` runs (a zombie counts as ended)."""
    if pid is None:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def read_pid(path: Path) -> int | None:
    """The first number in a pid file, or None when it is missing or empty."""
    try:
        text = Path(path).read_text().split()
    except OSError:
        return None
    return int(text[0]) if text and text[0].isdigit() else None


def terminate(pid: int, alive, wait_s: float, group: bool = False) -> None:
    """SIGTERM ``pid`` (its process group when ``group`` and it leads one), then SIGKILL if it lingers
    ``wait_s``; ``alive()`` says whether it still runs."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            if group and os.getpgid(pid) == pid:
                os.killpg(pid, sig)
            else:
                os.kill(pid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + wait_s
        while time.monotonic() < end and alive():
            time.sleep(0.1)
        if not alive():
            return
