"""Real run folders for the tests: the mission flown through the lockstep runner with oracle perception
and video (suv_a's front at 320x240, 10 Hz), once per test process and copied after; or cut short by
a SIGKILL of the flying process (tests/integration/test_replay.py, tests/integration/test_report.py)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.drivers.lockstep import run_lockstep


REPO = Path(__file__).resolve().parent.parent


SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0, "rate_hz": 10.0}


START = (7.0, 0.5, float(np.pi))


def record_flight(out: Path, car: str = "suv_a", sides=("front",), max_s: float = 60.0, seed: int = 1,
                  cut_at_s: float | None = None) -> Path:
    """Fly the mission through the lockstep runner (video on) and keep its run folder; ``cut_at_s``:
    the flying process is SIGKILLed at that simulated time, leaving the folder as a killed run does."""
    kwargs = dict(out_dir=str(out), sides=tuple(sides), camera=SMALL_CAMERA, max_time_s=max_s, start=START,
                  video=True, argv=["test"])
    if cut_at_s is None:
        run_lockstep(car, seed, **kwargs)
        return out
    code = (f"import os, signal\nfrom app.drivers import lockstep\ntick = lockstep._Flight._tick\n"
            f"def killing_tick(self, now, *args):\n"
            f"    if now >= {cut_at_s!r}:\n        os.kill(os.getpid(), signal.SIGKILL)\n"
            f"    return tick(self, now, *args)\n"
            f"lockstep._Flight._tick = killing_tick\nlockstep.run_lockstep({car!r}, {seed!r}, **{kwargs!r})\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "MUJOCO_GL": "egl"},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    return out


_RECORDED: dict[tuple, Path] = {}


def recorded_copy(out: Path, **kwargs) -> Path:
    """``record_flight(out, **kwargs)``, flown once per test process and copied after (lockstep runs are
    deterministic, so a copy is the same run; test_report.py and this file share it)."""
    key = tuple(sorted(kwargs.items()))
    if key not in _RECORDED or not _RECORDED[key].is_dir():
        _RECORDED[key] = record_flight(out, **kwargs)
        return out
    shutil.copytree(_RECORDED[key], out)
    return out
