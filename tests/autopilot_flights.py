"""Helpers of the tests that fly a real autopilot (tests/e2e/test_px4_sitl.py, tests/e2e/test_ardupilot_sitl.py):
the flight modes a link reported, the drone's velocity in its body frame, app processes spawned and
stopped, a run's events."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from app.links.telemetry import VehicleTelemetry

ROOT = Path(__file__).resolve().parent.parent


class ModeLog:
    """The flight modes the link reported, in order, sampled every 20 ms while the block runs."""

    def __init__(self, link):
        self.link, self.modes = link, []

    async def _sample(self):
        while True:
            mode = self.link.telemetry().flight_mode
            if not self.modes or self.modes[-1] != mode:
                self.modes.append(mode)
            await asyncio.sleep(0.02)

    async def __aenter__(self):
        self._task = asyncio.create_task(self._sample())
        return self

    async def __aexit__(self, *exc):
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        mode = self.link.telemetry().flight_mode  # the condition awaited may have come between two samples
        if not self.modes or self.modes[-1] != mode:
            self.modes.append(mode)


def horizontal_speed(t: VehicleTelemetry) -> float:
    return math.hypot(t.velocity_ned_m_s[0], t.velocity_ned_m_s[1])


def body_velocity(t: VehicleTelemetry) -> tuple[float, float, float]:
    """(forward, right, up) m/s: PX4's velocity estimate in the body frame at its current heading."""
    vn, ve, vd = t.velocity_ned_m_s
    c, s = math.cos(t.pose.yaw_rad), math.sin(t.pose.yaw_rad)
    return c * vn + s * ve, -s * vn + c * ve, -vd


async def mean_body_velocity(link, seconds: float) -> tuple[float, float, float]:
    """The mean of ``body_velocity`` over ``seconds``, sampled at 20 Hz.

    Directions are judged on PX4's velocity estimate, which its velocity controller tracks: on a
    loaded machine SIH's EKF position wandered up to ~0.5 m/s while the drone held zero velocity
    (and its heading ~2 deg/s), as large as a 1 m/s leg's displacement over a few seconds."""
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples.append(body_velocity(link.telemetry()))
        await asyncio.sleep(0.05)
    return tuple(sum(v[i] for v in samples) / len(samples) for i in range(3))


def describe(t: VehicleTelemetry) -> str:
    p = t.pose
    return (f"NED ({p.north_m:.2f}, {p.east_m:.2f}, {p.down_m:.2f}) yaw {math.degrees(p.yaw_rad):.1f} deg, "
            f"v {tuple(round(v, 2) for v in t.velocity_ned_m_s)}, mode {t.flight_mode.value}, armed {t.armed}, "
            f"in_air {t.in_air}, landed {t.landed}")


def _spawn(args, log_path: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    return subprocess.Popen([sys.executable, "-m", "app.cli", *args], cwd=ROOT, env=env,
                            stdout=open(log_path, "w"), stderr=subprocess.STDOUT, start_new_session=True)


def _stop(p: subprocess.Popen) -> None:
    for sig, wait_s in ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)):
        if p.poll() is not None:
            return
        p.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(wait_s)


def _events(path: Path) -> list[dict]:
    if not path.exists():
        return []
    text = path.read_text()
    return [json.loads(line) for line in text[:text.rfind("\n") + 1].splitlines() if line.strip()]


def _wait_until(predicate, timeout_s: float, proc: subprocess.Popen | None = None, period_s: float = 0.25):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value or (proc is not None and proc.poll() is not None):
            return value
        time.sleep(period_s)
    return predicate()
