"""Test-wide setup: render off-screen through EGL (the GL backend is fixed at mujoco's first import,
and some test modules import mujoco before any sitl module); the real PX4 SITL fixture."""

import os
import signal
import threading

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    """A ``px4_sitl.Px4Session`` for the module: ``px4.shared()`` / ``px4.fresh()`` give a running PX4 SITL
    (SIH) from ``MAVINSPECT_PX4_SITL``, each in its own tmp workdir; every PX4 it started is killed at the
    module's end. Skips, saying how to enable it, when the variable or the build is missing."""
    from px4_sitl import Px4Session, px4_or_skip

    session = Px4Session(px4_or_skip(), lambda: tmp_path_factory.mktemp("px4"))
    previous = None
    if threading.current_thread() is threading.main_thread():
        # A SIGTERM (e.g. `timeout`) would end pytest without this finally, leaving PX4 (its own session)
        # running on the ports: make it an interrupt, which tears the fixtures down.
        previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield session
    finally:
        session.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")
