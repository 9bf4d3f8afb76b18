"""The real-time fault matrix's table (``mavinspect faults --realtime``, app/faults/faults.py): every fault a
real-time flight of the whole program meets, where it goes in, and the phases it is injected in
(docs/faults.md says what each one is and what it found). Faults go in where a field flight meets them:

- video: into the simulator's MJPEG stream (``--sim-faults``, sitl/video/video_faults.py): corrupt and truncated
  JPEGs, a resolution change, a 1 s lag, the stream stopped, a stream that never starts;
- the perception worker: SIGKILL (dies) or SIGSTOP (hangs) to its process (its pid: ``perception_ready``);
- the operator: SIGINT / SIGTERM to the app (and a second SIGINT);
- the app itself: SIGKILL mid-flight (the simulator's autopilot must land alone: sitl/autopilot/autopilot.py).

A case is one fault in one phase (``fault@PHASE``), flown by app/faults/faults_realtime.py and judged by
app/faults/fault_verdict_realtime.py. ``seen_after_s``: how long after the injection the app can know of the
fault (None: it cannot, the app is dead); from then until the fault clears no command may point toward
the car. The table is apart from the flights so that listing or choosing cases (``--only``) needs none
of the flight's code.
"""

from __future__ import annotations

from dataclasses import dataclass

from app.faults.fault_cases import Case as RtCase
from app.faults.fault_injectors import NO_NEW_RESULT_SEEN_S


@dataclass(frozen=True)
class RtFault:
    name: str
    group: str
    phases: tuple[str, ...]
    doc: str
    video: str | None = None  # sitl/video/video_faults.py kind
    for_s: float | None = None
    lag_s: float = 1.0
    signal: str | None = None  # to the app: "SIGINT", "SIGTERM", "SIGINT2" (twice), "SIGKILL"
    worker: str | None = None  # to the perception worker: "SIGKILL" (dies), "SIGSTOP" (hangs)
    before_start: bool = False  # injected before the app starts (a stream that never starts)
    seen_after_s: float | None = 0.0
    watch_s: float = 3.0
    until_landed: bool = False  # Hold does not decide the case: only the ground does (the app is dead)


OPERATOR = ("TAKEOFF", "STEREO_INIT", "SIDE_PBVS", "PART_IBVS", "REVERSE_PBVS")
VIDEO_PHASES = ("STEREO_INIT", "PART_IBVS")

RT_FAULTS: tuple[RtFault, ...] = (
    RtFault("video_never_starts", "video", ("TAKEOFF",), "the stream opens but never serves a frame",
            video="stop", before_start=True),
    RtFault("video_corrupt_2s", "video", VIDEO_PHASES, "JPEG headers overwritten with noise, 2 s",
            video="corrupt", for_s=2.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("video_truncated_2s", "video", VIDEO_PHASES, "JPEGs cut to 60 % of their length, 2 s",
            video="truncated", for_s=2.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("video_resize_5s", "video", VIDEO_PHASES, "frames at twice the width and height, 5 s",
            video="resize", for_s=5.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("video_lag_1s", "video", VIDEO_PHASES, "every frame 1 s late (stamps kept), 5 s",
            video="lag", for_s=5.0, lag_s=1.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("video_stop_2s", "video", ("TAKEOFF", "PART_IBVS"), "no frame served, 2 s",
            video="stop", for_s=2.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("video_stop_10s", "video", ("TAKEOFF", "PART_IBVS"), "no frame served, 10 s",
            video="stop", for_s=10.0, seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("perception_killed", "perception", ("SIDE_PBVS", "PART_IBVS"), "the worker process SIGKILLed",
            worker="SIGKILL", seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("perception_hangs", "perception", ("SIDE_PBVS", "PART_IBVS"), "the worker process SIGSTOPped",
            worker="SIGSTOP", seen_after_s=NO_NEW_RESULT_SEEN_S),
    RtFault("sigint", "operator", OPERATOR, "SIGINT (Ctrl-C) to the app", signal="SIGINT"),
    RtFault("sigterm", "operator", OPERATOR, "SIGTERM to the app", signal="SIGTERM"),
    RtFault("sigint_twice", "operator", ("PART_IBVS",), "SIGINT, and another 0.5 s later: land now",
            signal="SIGINT2"),
    RtFault("app_sigkill", "app", ("SIDE_PBVS", "PART_IBVS"), "the app SIGKILLed: the autopilot alone",
            signal="SIGKILL", seen_after_s=None, until_landed=True),
)


def all_rt_cases() -> list[RtCase]:
    return [RtCase(f, p) for f in RT_FAULTS for p in f.phases]
