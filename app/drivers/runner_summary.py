"""summary.json of a real-time run: what the real-time runner (app/drivers/runner.py) reports once it ends.

The run's outcome and times; what the truth saw (collisions, clearance; None without a truth monitor)
and the parts with their scores; the setpoint stream's health (gaps, sends, watchdog trips) and the
collector's pauses; the mission's re-estimation jobs and time per state; the video's frames seen,
dropped, perceived, bad, of the wrong size and late (app/drivers/stream_guards.py), the perception's latency;
the frames recorded and the mission's final state, captured and skipped parts. It only reads the
runner's state: apart from the runner, the list of what a run reports stays in one place.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from app.drivers.mission_tick import part_entries, percentile_ms

if TYPE_CHECKING:
    from app.drivers.runner import RealtimeRunner


def realtime_summary(runner: RealtimeRunner) -> dict:
    """``runner``'s summary, as its ``run_mission`` returns it at the end (``run_realtime`` writes it)."""
    worker = runner.worker
    dropped = int(getattr(runner.video, "frames_dropped", 0) or 0) + (worker.frames_dropped if worker else 0)
    jobs = getattr(getattr(runner.mission, "car", None), "jobs", None)  # mission/jobs.py
    mission_time = (None if runner.mission_start_s is None
                    else (runner.mission_end_s or runner.now()) - runner.mission_start_s)
    return {
        "outcome": runner.outcome or "aborted: the run ended before the mission did",
        "duration_s": runner.now(),
        "collisions": runner.collisions if runner.truth is not None else None,
        "min_clearance_m": None if not math.isfinite(runner.core.min_clearance_m) else runner.core.min_clearance_m,
        "parts": part_entries(runner.mission.plan, runner.run.captures, scored=runner.truth is not None),
        "setpoint_gap_p99_ms": percentile_ms(runner.streamer.gaps_s, 99.0),
        "setpoint_gap_max_ms": percentile_ms(runner.streamer.gaps_s, 100.0),
        "setpoints_sent": runner.streamer.sent,
        "watchdog_trips": runner.streamer.trips,
        "gc_pauses": runner.gc_pauses.as_dict(),  # the collector's stop-the-world pauses (app/drivers/gc_pauses.py)
        # re-estimation jobs started, and those a tick had to wait for (not done JOB_DELAY_TICKS later)
        "mission_jobs_started": getattr(jobs, "started", None),
        "mission_jobs_late": getattr(jobs, "late", None),
        # ticks at which a due job was not done and was taken later (real time never waits: mission/jobs.py)
        "mission_jobs_deferred": getattr(jobs, "deferred", None),
        "time_per_state_s": dict(runner.core.time_per_state_s),
        "mission_time_s": mission_time,
        "frames_seen": runner.frames_seen,
        "frames_dropped": dropped,
        "frames_processed": worker.frames_done if worker else 0,
        "frames_bad": int(getattr(runner.video, "frames_bad", 0) or 0),
        "frames_wrong_size": runner.guards.frames_wrong_size,
        "frames_late": runner.guards.frames_late,
        "perception_latency_p50_ms": percentile_ms(runner.latencies_s, 50.0),
        "perception_latency_p99_ms": percentile_ms(runner.latencies_s, 99.0),
        "video_frames_recorded": getattr(runner.run.video, "frames_written", 0),
        "final_state": None if runner.last_out is None else runner.last_out.state,
        "captured": list(getattr(getattr(runner.mission, "progress", None), "captured", [])),
        "skipped": list(getattr(getattr(runner.mission, "progress", None), "skipped", [])),
    }