"""A real ArduCopter SITL for the tests, found through ``MAVINSPECT_ARDUPILOT_SITL``.

``MAVINSPECT_ARDUPILOT_SITL`` names a folder holding ArduPilot's ``run`` script, ``bin/arducopter`` and
``params/`` (this machine: ``../shared/autopilots/ardupilot-sitl``; a relative path is taken from the
repository root). Without it, or without ``run`` in it, :func:`ardupilot_or_skip` skips the test and
says how to fly the real one.

Starting and stopping one ArduCopter (``ArduPilotSitl``: ``run`` from a scratch folder with the tests'
``extra_params`` appended to ``sitl.parm``, the wait for the ports, the guard of PX4's own) is
sitl/autopilot/ardupilot_build.py, shared with ``mavinspect autopilot start ardupilot``; this file adds the skip
and one ArduPilot per test module (``ArduPilotSession``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.autopilot.ardupilot_build import ArduPilotSitl
from sitl.autopilot.autopilot_builds import BUILDS, GCS_PORT, OFFBOARD_PORT, locate  # noqa: F401 (the ports: for the tests)

ENV_VAR = BUILDS["ardupilot"].env_var
SKIP_HINT = BUILDS["ardupilot"].skip_hint()


def ardupilot_sitl_dir() -> tuple[Path | None, str]:
    """(the ArduPilot SITL folder, "") when ``MAVINSPECT_ARDUPILOT_SITL`` names one with ``run`` and
    ``bin/arducopter``; else (None, why)."""
    return locate("ardupilot", use_default=False)


def ardupilot_or_skip() -> Path:
    """The ArduPilot SITL folder, or skip the calling test with the reason."""
    folder, why = ardupilot_sitl_dir()
    if folder is None:
        pytest.skip(why)
    return folder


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
