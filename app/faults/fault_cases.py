"""The fault matrix's table: every fault a lockstep flight can meet, its injector, and the phases it is
injected in (`mavinspect faults`, app/faults/faults.py; docs/faults.md says what each one is).

A fault is injected when the mission first enters a phase (app/faults/fault_flight.py triggers it) and lasts
``duration_s`` (None: to the end of the flight). It enters the flight only through the hooks of
app/drivers/flight_hooks.py: the frames, the perception's results, the mission tick, or a wrapped link,
autopilot port or state method. ``seen_after_s``: how long after the injection the app can know of
it (None: it cannot, e.g. a confidently wrong part); from then until the fault clears no command may
point toward the car (app/faults/fault_flight.py checks it in ticks.jsonl).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from app.faults.fault_injectors import (NO_NEW_RESULT_SEEN_S, CommandBreach, Fault, KeypointsNan,  # noqa: F401
                                        KeypointsOutside, NoCar, StateRaises, StepHangs, VideoFreeze, VideoStop,
                                        WrongPart)
from app.faults.vehicle_faults import (ArmingRefused, Battery, LinkLost, ModeSwitched, OdometryReset, TelemetryFault,
                                       WindGust)

PHASES = ("TAKEOFF", "STEREO_INIT", "SIDE_PBVS", "PART_IBVS", "REVERSE_PBVS")
VISION = PHASES[1:]  # where the mission uses what the camera sees
FLYING = PHASES  # the drone is in the air in every phase (TAKEOFF: injected while climbing)
# A strong gust for a 1.5 kg multirotor (a fresh breeze's gusts; about 1.8 N of drag on the simulated drone).
GUST_M_S = 5.0


@dataclass(frozen=True)
class FaultSpec:
    name: str
    group: str
    phases: tuple[str, ...]
    make: Callable[[], Fault]
    doc: str
    safety: dict | None = None  # SafetyConfig overrides for this fault's flights


FAULTS: tuple[FaultSpec, ...] = (
    FaultSpec("video_freeze_3s", "video", VISION, lambda: VideoFreeze(3.0), VideoFreeze.__doc__),
    FaultSpec("video_stop_2s", "video", PHASES, lambda: VideoStop(2.0), VideoStop.__doc__),
    FaultSpec("video_stop_10s", "video", PHASES, lambda: VideoStop(10.0), VideoStop.__doc__),
    FaultSpec("keypoints_nan", "perception", VISION, KeypointsNan, KeypointsNan.__doc__),
    FaultSpec("keypoints_outside", "perception", VISION, KeypointsOutside, KeypointsOutside.__doc__),
    FaultSpec("no_car", "perception", VISION, NoCar, NoCar.__doc__),
    FaultSpec("wrong_part", "perception", ("PART_IBVS", "REVERSE_PBVS"), WrongPart, WrongPart.__doc__),
    FaultSpec("state_raises", "control", PHASES, StateRaises, StateRaises.__doc__),
    FaultSpec("step_hangs_1s", "control", PHASES, lambda: StepHangs(1.0), StepHangs.__doc__),
    FaultSpec("step_hangs_10s", "control", PHASES, lambda: StepHangs(10.0), StepHangs.__doc__),
    FaultSpec("breach_clearance", "control", ("SIDE_PBVS", "PART_IBVS", "REVERSE_PBVS"),
              lambda: CommandBreach(1.0, 6.0), CommandBreach.__doc__),
    FaultSpec("breach_geofence", "control", ("SIDE_PBVS", "REVERSE_PBVS"), lambda: CommandBreach(-1.0, 6.0),
              CommandBreach.__doc__, safety={"geofence_radius_m": 6.0}),
    FaultSpec("link_lost_0.5s", "vehicle", PHASES, lambda: LinkLost(0.5), LinkLost.__doc__),
    FaultSpec("link_lost_5s", "vehicle", PHASES, lambda: LinkLost(5.0), LinkLost.__doc__),
    FaultSpec("offboard_left", "vehicle", PHASES, ModeSwitched, ModeSwitched.__doc__),
    FaultSpec("arming_refused", "vehicle", ("TAKEOFF",), ArmingRefused, ArmingRefused.__doc__),
    FaultSpec("telemetry_nan", "vehicle", PHASES, lambda: TelemetryFault(1.0), TelemetryFault.__doc__),
    FaultSpec("telemetry_jump_5m", "vehicle", PHASES, lambda: TelemetryFault(1.0, 5.0), TelemetryFault.__doc__),
    FaultSpec("odometry_reset", "vehicle", PHASES, OdometryReset, OdometryReset.__doc__),
    FaultSpec("wind_gust", "vehicle", FLYING, lambda: WindGust(GUST_M_S, 2.0),
              f"a {GUST_M_S:g} m/s gust toward the car for 2 s (WindGust)"),
    FaultSpec("battery_low", "vehicle", PHASES, lambda: Battery(18.0), "charge 18 %: under the mission's 20 %"),
    FaultSpec("battery_critical", "vehicle", PHASES, lambda: Battery(5.0),
              "charge 5 %: under the autopilot's critical 7 % (it lands by itself)"),
)


@dataclass(frozen=True)
class Case:
    """One fault in one phase, ``fault@PHASE``: a FaultSpec here, an RtFault in the real-time table
    (app/faults/fault_cases_realtime.py), both with a ``name`` and their ``phases``."""

    fault: FaultSpec
    phase: str

    @property
    def name(self) -> str:
        return f"{self.fault.name}@{self.phase}"


def all_cases() -> list[Case]:
    return [Case(f, p) for f in FAULTS for p in f.phases]
