"""Test-wide setup: render off-screen through EGL (the GL backend is fixed at mujoco's first import,
and some test modules import mujoco before any sitl module); the layers' markers; the real PX4 and
ArduPilot SITL fixtures.

The tests are in three layers, each marked by its folder: ``unit`` (pure functions and the mission on
its kinematic bench, no simulator, process or network), ``integration`` (one process: the MuJoCo
simulator, the CNNs, MAVLink on the loopback, the lockstep runner), ``e2e`` (whole programs in real
time: the CLI, the real-time runner over MAVSDK, the real autopilots). ``slow`` marks what takes more
than a few seconds (every e2e module, and integration modules that fly or train): ``pytest -m "not
slow"`` is the quick loop. Shared helpers live beside this file (tests/ is on ``sys.path``):
mission_bench, fake_autopilot, cnn_doubles, recordings, px4_sitl, ardupilot_sitl, autopilot_flights,
runner_flight, video_frames.

Both autopilots use UDP 14540 and 14550: each fixture is module-scoped and stops its autopilot at its
module's end, and both modules are in the one ``realtime`` xdist group (run in file order on one worker),
so a PX4 module and an ArduPilot module never fly at once; sitl/autopilot/ardupilot_build.py also waits for the ports and holds PX4's own while ArduPilot runs."""

import os
import signal
import threading

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

LAYERS = ("unit", "integration", "e2e")


# Modules that fly in real time, time the wall clock or bind fixed ports (the autopilots' 14540/14550):
# with pytest-xdist (pyproject.toml: -n 2 --dist loadgroup) they run one after another on one worker, in
# file order, while the other worker runs everything else beside them: each real-time flight has a CPU-bound
# neighbour, as on a laptop that runs other things. Every other module is one group (its module fixtures
# are built once).
REALTIME_MODULES = {"integration/" + m for m in (
    "test_follow.py", "test_links.py", "test_mavlink_face.py", "test_mavsdk_client.py", "test_video.py",
    "test_video_server.py", "test_perception_worker.py", "test_oracle.py")} | {"unit/test_runner_parts.py"}


# Modules whose tests are spread over the workers one by one (each a separate lockstep flight).
SPREAD_MODULES = {"integration/test_faults.py"}


def xdist_group_of(item) -> str:
    layer, module = item.path.parent.name, item.path.name
    if layer == "e2e" or f"{layer}/{module}" in REALTIME_MODULES:
        return "realtime"
    return item.nodeid if f"{layer}/{module}" in SPREAD_MODULES else f"{layer}/{module}"


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the xdist_group marks
def pytest_collection_modifyitems(config, items):
    for item in items:
        layer = item.path.parent.name
        if layer in LAYERS:
            item.add_marker(layer)
        if layer == "e2e":
            item.add_marker("slow")
        item.add_marker(pytest.mark.xdist_group(xdist_group_of(item)))


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    """A ``px4_sitl.Px4Session`` for the module: ``px4.shared()`` / ``px4.fresh()`` give a running PX4 SITL
    (SIH) from ``MAVINSPECT_PX4_SITL``, each in its own tmp workdir; every PX4 it started is killed at the
    module's end. Skips, saying how to enable it, when the variable or the build is missing."""
    from px4_sitl import Px4Session, px4_or_skip

    yield from _stopped_at_the_end(Px4Session(px4_or_skip(), lambda: tmp_path_factory.mktemp("px4")))


def _stopped_at_the_end(session):
    """Yield ``session``, closing it at the end, also on a SIGTERM (e.g. `timeout`), which would otherwise
    end pytest without this finally and leave the autopilot (its own session) running on the ports."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _interrupt)  # an interrupt tears the fixtures down
    try:
        yield session
    finally:
        session.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


# The tests' ArduCopter: the shared build's parameters plus these (sitl/autopilot/ardupilot_build.py appends them).
ARDUPILOT_TEST_PARAMS = (
    # A downward rangefinder (SITL's simulated one, 0.1-8 m, pitch 270), as the app's altitude floor reads.
    "RNGFND1_TYPE 100", "RNGFND1_ORIENT 25", "RNGFND1_MIN 0.1", "RNGFND1_MAX 8",
    # No streams on the API link (SERIAL0 -> 14540), as ArduCopter's own defaults: the link must ask for
    # what it reads (app/links/link_mavsdk.py ARDUPILOT_RATES_HZ). The ground-station link keeps its rates.
    "MAV1_RAW_SENS 0", "MAV1_EXT_STAT 0", "MAV1_RC_CHAN 0", "MAV1_POSITION 0", "MAV1_EXTRA1 0", "MAV1_EXTRA2 0",
    "MAV1_EXTRA3 0",
)


@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory):
    """An ``ardupilot_sitl.ArduPilotSession`` for the module: ``ardupilot.shared()`` gives a running ArduCopter
    SITL from ``MAVINSPECT_ARDUPILOT_SITL`` (started once, ~40 s, in a tmp workdir, with
    ``ARDUPILOT_TEST_PARAMS``); it is killed at the module's end. Skips, saying how to enable it, when the
    variable or the build is missing."""
    from ardupilot_sitl import ArduPilotSession, ardupilot_or_skip

    yield from _stopped_at_the_end(ArduPilotSession(ardupilot_or_skip(), lambda: tmp_path_factory.mktemp("ardupilot"),
                                                    ARDUPILOT_TEST_PARAMS))
