"""``mavinspect autopilot start px4-sih --dir DIR`` against the REAL PX4 SIH build: one command starts PX4 and
``sim follow``, both are up (follow's video serves a frame rendered from PX4's pose, PX4's heartbeat reaches
the offboard port the printed ``mavinspect fly`` connects to), and a SIGTERM stops both with nothing left.

Runs when ``MAVINSPECT_PX4_SITL`` names a PX4 SIH build (as tests/e2e/test_px4_sitl.py), else skips saying
so; it also skips while another autopilot or MAVLink client holds PX4's fixed ports (one at a time).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from px4_sitl import OFFBOARD_PORT, mavlink_frames, px4_or_skip
from sitl.autopilot.autopilot_builds import GCS_PORT, PX4_LOCAL_PORTS, process_alive, read_pid, tcp_port_taken, udp_port_taken

pytestmark = pytest.mark.px4

ROOT = Path(__file__).resolve().parents[2]
READY_S = 120.0  # PX4 ~5 s, then follow's MuJoCo scene and renderer on a busy machine
MSG_HEARTBEAT = 0


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(predicate, timeout_s: float, proc: subprocess.Popen, what: str, log: Path):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        assert proc.poll() is None, f"the command exited ({proc.returncode}) before {what}:\n{log.read_text()}"
        time.sleep(0.5)
    raise AssertionError(f"no {what} within {timeout_s:g} s:\n{log.read_text()}")


def _first_jpeg(url: str, timeout_s: float = 30.0) -> bool:
    with urllib.request.urlopen(url, timeout=timeout_s) as r:
        data, end = b"", time.monotonic() + timeout_s
        while b"\xff\xd8" not in data and time.monotonic() < end:
            data += r.read(4096)
    return b"\xff\xd8" in data


def _heartbeat_on(port: int, timeout_s: float = 15.0) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", port))
        s.settimeout(1.0)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                datagram, _ = s.recvfrom(65535)
            except socket.timeout:
                continue
            if any(msg_id == MSG_HEARTBEAT for msg_id, _ in mavlink_frames(datagram)):
                return True
    return False


def _ours_left(pids: list[int], marker: str) -> list[str]:
    """Processes still running that this test started: the recorded pids, or any whose command line names DIR."""
    left = [f"pid {p}" for p in pids if process_alive(p)]
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and process_alive(int(entry.name)):
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmdline and int(entry.name) != os.getpid():
                left.append(f"pid {entry.name}: {cmdline[:120]}")
    return left


def test_autopilot_start_runs_px4_and_follow_then_a_sigterm_stops_both(tmp_path):
    px4_or_skip()
    taken = [p for p in (OFFBOARD_PORT, GCS_PORT, *PX4_LOCAL_PORTS) if udp_port_taken(p)]
    if taken:
        pytest.skip(f"UDP port(s) {taken} in use by another autopilot or MAVLink client: one PX4 at a time")
    video_port = _free_tcp_port()
    assert not tcp_port_taken(video_port)
    out, log = tmp_path / "ap", tmp_path / "command.log"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "autopilot", "start", "px4-sih", "--dir", str(out),
                             "--video-port", str(video_port)], cwd=ROOT, stdout=open(log, "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    pids: list[int] = []
    try:
        _wait_for(lambda: "Ctrl-C here stops both" in log.read_text(), READY_S, proc, "ready line", log)
        text = log.read_text()
        assert (f"mavinspect fly --connect udpin://0.0.0.0:{OFFBOARD_PORT} --video http://127.0.0.1:{video_port}/video "
                "--mjpeg --config config/fly/px4_sitl.yaml") in text, text
        pids = [read_pid(out / "autopilot.pid"), read_pid(out / "follow.pid")]
        assert all(process_alive(p) for p in pids), (pids, text)
        assert (out / "px4-sih" / "px4.log").is_file() and (out / "follow.log").is_file()
        assert _heartbeat_on(OFFBOARD_PORT), "no PX4 heartbeat on the offboard port"
        assert _first_jpeg(f"http://127.0.0.1:{video_port}/video"), "follow served no frame"  # from PX4's pose
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, log.read_text()
        assert "both stopped" in log.read_text()
        assert not list(out.glob("*.pid"))
        assert not _ours_left(pids, str(out)), _ours_left(pids, str(out))
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        for pid in pids:  # a command that failed to stop them: do not leave them to the next test
            if pid and process_alive(pid):
                os.kill(pid, signal.SIGKILL)
