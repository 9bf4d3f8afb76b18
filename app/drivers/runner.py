"""The real-time mission runner: ``await run_realtime(link, video, perception_factory, mission, camera,
safety, run)`` flies one mission on a live vehicle link and video stream (docs/design.md "Data flow").

Tasks of one ``asyncio.TaskGroup``:

- frames: the newest frame wins (the source drops and counts the rest); each frame is
  recorded, remembered briefly for captures, and submitted to the perception worker (a separate,
  lower-priority process: app/drivers/perception_worker.py, where the newest frame wins again);
- detections: each result's capture stamp is mapped onto the runner's clock
  (``runner_parts.ClockMap``) and paired with the odometry at that time (``PoseHistory``);
  a simulated perception latency holds results back (``DelayLine``, ``perception_delay_s``);
- ticks: at ``tick_hz`` the tick core (app/drivers/tick_core.py: observation, mission step, safety filter,
  the log's lines; the same code the lockstep runner drives) runs on its own thread, so a slow or
  hung step never stops the setpoint stream; this task logs its result and starts its action;
- setpoints: ``SetpointStreamer`` at >= 20 Hz with its watchdog (stale command -> zero, event);
- watcher: telemetry into the pose history, then ``runner_parts.TelemetryWatch``: flight-mode
  changes, battery, link loss, a stalled mission, the run's time limit;

A frame of the wrong size or late is not perceived (app/drivers/stream_guards.py). The take-off (the mission's
first step) waits, at most ``takeoff_wait_s``, for a video frame and a perception result; without both
nothing is armed and the outcome is ``not flown: ...`` (app/drivers/takeoff_gate.py). The settings are
``RunnerConfig`` (app/drivers/runner_config.py), the summary app/drivers/runner_summary.py's.

Failures the mission handles itself (state ABORT, then land): vehicle left offboard, low
battery, a short link drop. Failures the runner handles (:meth:`RealtimeRunner.emergency`:
hover, stop offboard (PX4: Hold), land, wait for the ground; app/drivers/runner_emergency.py): operator abort (SIGINT, SIGTERM; a
second SIGINT lands at once), link lost for ``link_end_s``, offboard refused, a mission stalled for
``stall_s`` or raising, the perception worker dead or busy on one frame for ``perception_hang_s``,
the time limit. ``summary.json`` carries ``setpoint_gap_p99_ms``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from typing import Callable

import numpy as np

from control.geometry import PinholeCamera
from control.safety import SafetyFilter
from control.types import PoseNed
from mission.observation import Action

from app.drivers.mission_tick import capture_meta, planned_parts
from app.drivers.perception_worker import PerceptionUnavailable, PerceptionWorker
from app.drivers.frame_guard import RepeatedFrames
from app.drivers.gc_pauses import GcPauses
from app.drivers.pose_history import PoseHistory
from app.drivers.runner_config import RunnerConfig
from app.drivers.runner_emergency import RunnerEmergency
from app.drivers.runner_parts import (ClockMap, DelayLine, FrameRecorderThread, MissionThread, SignalAborts, TelemetryWatch,
                                      TruthMonitor)
from app.drivers.runner_summary import realtime_summary
from app.drivers.setpoints import SetpointStreamer
from app.drivers.status import StatusLine, status_text
from app.drivers.stream_guards import StreamGuards
from app.drivers.takeoff_gate import TakeoffGate
from app.drivers.tick_core import TickCore, TickInput

log = logging.getLogger(__name__)


class RealtimeRunner(RunnerEmergency):
    def __init__(self, link, video, perception_factory, mission, camera: PinholeCamera, safety: SafetyFilter,
                 run, cfg: RunnerConfig = RunnerConfig(), truth: TruthMonitor | None = None,
                 status: StatusLine | None = None, clock: Callable[[], float] = time.monotonic):
        self.link, self.video, self.factory, self.mission = link, video, perception_factory, mission
        self.camera, self.safety, self.run, self.cfg, self.truth = camera, safety, run, cfg, truth
        self.status = StatusLine() if status is None else status
        self._clock = clock
        self.t0 = clock()
        self.history = PoseHistory()
        self.gc_pauses = GcPauses()
        self.clock_map = ClockMap(min_latency_s=cfg.video_latency_s)
        self.streamer = SetpointStreamer(link.send_velocity_body, self.now, cfg.setpoint_hz, cfg.watchdog_s,
                                         on_event=self.event)
        self.core = TickCore(mission, safety)
        self.done = asyncio.Event()
        self.outcome: str | None = None
        self.emergency_reason: str | None = None
        self._emergency_task: asyncio.Task | None = None
        self.worker: PerceptionWorker | None = None
        self.detections = None  # newest, stamps on the runner clock
        delay = cfg.video_latency_s + cfg.perception_delay_s if cfg.perception_delay_s > 0 else 0.0
        self.delayed = DelayLine(delay)  # results not yet due for the mission
        self.det_by_index: dict[int, object] = {}
        self.frames: dict[int, object] = {}
        self.recorder: FrameRecorderThread | None = None
        self.frames_seen = 0
        self.latencies_s: list[float] = []
        self.last_out = None
        self.mission_start_s: float | None = None
        self.mission_end_s: float | None = None
        self.collisions = 0
        self.watch = TelemetryWatch(cfg.link_end_s, cfg.stall_s, cfg.max_duration_s, mission.cfg.abort.low_battery_pct)
        self.signals = SignalAborts(self.request_abort, self.land_now)
        self._land_now = asyncio.Event()  # a second SIGINT: no hover, no Hold, land
        self._act_lock = asyncio.Lock()  # one link action at a time (an emergency's Land raced a late takeoff)
        self._arm_sent = False
        self.repeated = RepeatedFrames(self.event)  # app/drivers/frame_guard.py
        self.guards = StreamGuards(camera, video, self.clock_map, cfg.max_frame_late_s, self.event, self.now)
        self.takeoff = TakeoffGate(cfg.takeoff_wait_s)

    # --- clock and log ------------------------------------------------------------------------

    def now(self) -> float:
        return self._clock() - self.t0

    def event(self, record: dict) -> None:
        self.run.event(record)
        if record["kind"] in ("watchdog", "emergency", "offboard_rejected", "action_failed", "link_lost", "abort"):
            log.warning("%s", {k: v for k, v in record.items() if k != "t_s"})

    # --- the run ------------------------------------------------------------------------------

    async def run_mission(self) -> dict:
        self.signals.install()
        self.mission_thread = MissionThread(self._clock)
        self.gc_pauses.start()
        try:
            if self.factory is not None:
                self.worker = PerceptionWorker(self.factory)
                await self.worker.start()
                self.event({"t_s": self.now(), "kind": "perception_ready", "pid": self.worker.pid})
            try:
                async with asyncio.TaskGroup() as tg:
                    tasks = [tg.create_task(c, name=n) for n, c in (
                        ("frames", self._frames()), ("detections", self._detections()),
                        ("ticks", self._ticks()), ("setpoints", self.streamer.run()), ("watcher", self._watch()))]
                    await self.done.wait()
                    for t in tasks:
                        t.cancel()
            except* Exception as group:
                error = group.exceptions[0]
                self.event({"t_s": self.now(), "kind": "runner_error", "error": f"{type(error).__name__}: {error}"})
                await self._emergency_now(f"runner error: {type(error).__name__}: {error}")
                if self.mission_start_s is None:  # the mission never stepped: nothing was armed
                    self.outcome = f"not flown: {type(error).__name__}: {error}"
        finally:
            self.gc_pauses.stop()
            self.signals.remove()
            self.mission_thread.close()
            self.status.done()
            if self.worker is not None:
                await self.worker.close()
            if self.recorder is not None:
                await asyncio.to_thread(self.recorder.close)
        return realtime_summary(self)  # app/drivers/runner_summary.py

    # --- tasks --------------------------------------------------------------------------------

    async def _frames(self) -> None:
        async for frame in self.video:
            received = self._clock()
            self.clock_map.observe(frame.stamp_s, received)
            self.frames_seen += 1
            if not self.guards.right_size(frame) or self.guards.late(frame):
                continue
            if self.cfg.record_video and self.recorder is None:
                h, w = frame.image.shape[:2]
                self.recorder = FrameRecorderThread(self.run.open_video(self.cfg.video_fps, (w, h)))
            if self.recorder is not None:
                self.recorder.write(frame)
            self.frames[frame.index] = frame
            while len(self.frames) > self.cfg.keep_frames:
                self.frames.pop(next(iter(self.frames)))
            if self.worker is None:
                self.takeoff.first_frame.set()
            elif not self.repeated.repeat(frame.image, self.now()):
                self.worker.submit(frame.image, frame.stamp_s, frame.index)  # a frozen stream's repeats are not
                self.takeoff.first_frame.set()

    async def _detections(self) -> None:
        if self.worker is None:
            return
        while True:
            try:
                res = await self.worker.get()
            except PerceptionUnavailable as exc:
                self.event({"t_s": self.now(), "kind": "perception_failed", "error": str(exc)})
                # A dead worker does not come back: the mission would hover, then fly its waypoints on
                # odometry alone and skip part after part on timeouts. Land now instead.
                self.emergency(f"perception lost: {exc}")
                return
            if res.detections is None or not self.clock_map.ready:
                continue
            self.takeoff.first_answer.set()
            stamp = self.clock_map.local(res.stamp_s) - self.t0
            det = dataclasses.replace(res.detections, stamp_s=stamp)
            self.latencies_s.append(res.received_s - self.t0 - stamp)
            self.det_by_index[det.frame_index] = det
            while len(self.det_by_index) > self.cfg.keep_frames:
                self.det_by_index.pop(next(iter(self.det_by_index)))
            self.delayed.push(det)
            self._deliver()

    def _deliver(self) -> None:
        """The newest result now due becomes the mission's (an older frame never replaces a newer one)."""
        det = self.delayed.ready(self.now())
        if det is not None and (self.detections is None or det.frame_index > self.detections.frame_index):
            self.detections = det

    async def _ready_for_takeoff(self) -> bool:
        """The first mission step arms and takes off: only through the take-off gate (app/drivers/takeoff_gate.py).
        Refused, nothing is armed and the run ends with outcome ``not flown: ...``."""
        reason = await self.takeoff.refusal(self.worker is not None, self.video)
        if reason is not None:
            self.event({"t_s": self.now(), "kind": "takeoff_refused", "reason": reason,
                        "frames_seen": self.frames_seen,
                        "perception_results": 0 if self.worker is None else self.worker.frames_done})
            self.outcome = reason
            self.mission_end_s = self.now()
            self.done.set()
            return False
        self.event({"t_s": self.now(), "kind": "takeoff_ready", "frames_seen": self.frames_seen,
                    "clock_s": self._clock()})  # the runner's clock (time.monotonic) at this t_s
        return True

    async def _ticks(self) -> None:
        if not await self._ready_for_takeoff():
            return
        period, next_s, last_s = 1.0 / self.cfg.tick_hz, self.now(), None
        while not self.done.is_set():
            if self.emergency_reason is None:
                now = self.now()
                await self._tick(now, period if last_s is None else now - last_s)
                last_s = now
            next_s += period
            await asyncio.sleep(max(0.0, next_s - self.now()))

    async def _tick(self, now: float, dt_s: float) -> None:
        self._deliver()
        tel = self.link.telemetry()
        det = self.detections
        pose_cap = None if det is None else self.history.at(det.stamp_s)
        truth_ned, clearance = self._truth(det)
        tick = TickInput(now, tel, det, pose_cap, dt_s, truth_ned=truth_ned, clearance_m=clearance)
        try:  # the whole step on the mission thread: a slow or hung step never stalls the setpoints
            result = await self.mission_thread.call(self.core.step, tick)
        except Exception as exc:
            self.event({"t_s": now, "kind": "mission_error", "error": f"{type(exc).__name__}: {exc}"})
            self.emergency(f"mission error: {type(exc).__name__}: {exc}")
            return
        if self.emergency_reason is not None:  # the step outlived an emergency: ignore it
            return
        now = self.now()  # command age counts from now; the log keeps the observation's time
        self.mission_start_s = now if self.mission_start_s is None else self.mission_start_s
        out = self.last_out = result.out
        self.streamer.set(result.command, now)
        for e in result.events:
            self.event(e)
        for request in result.captures:
            await self._capture(request)
        self.run.tick(result.tick)
        if out.action is not Action.NONE:
            asyncio.get_running_loop().create_task(self._act(out.action))
        speed = float(np.linalg.norm(tel.velocity_ned)) if tel.has_position else 0.0
        self.status.update(status_text(now, out.state, out.part, out.feature_error, speed,
                                       tel.flight_mode.value, tel.battery_pct))
        if out.finished:
            self.outcome = self.outcome or _outcome_of(self.mission)
            self.mission_end_s = now
            self.done.set()

    def _truth(self, det) -> tuple[PoseNed | None, float | None]:
        if self.truth is None:
            return None, None
        for e in self.truth.pop_events():
            t = e.get("time_s")
            local = self.clock_map.local(t) - self.t0 if (t is not None and self.clock_map.ready) else self.now()
            self.event({**e, "t_s": local, "source": "simulator", "sim_time_s": t})
            self.collisions += e.get("kind") == "collision"
        return self.truth.pose_and_clearance(None if det is None else det.frame_index)

    async def _capture(self, request) -> None:
        part, index = request.part, request.frame_index
        frame, det = self.frames.get(index), self.det_by_index.get(index)
        if frame is None:
            self.event({"t_s": request.t_s, "kind": "capture_failed", "source": "runner", "part": part,
                        "frame_index": index, "error": "the frame is no longer kept"})
            return
        target = next(p.area_target_pct for p in planned_parts(self.mission.plan) if p.name == part)
        mask = None if det is None else det.mask_of(self.mission.plan.category.instance_id(part))
        stamp = None if det is None else det.stamp_s
        meta = capture_meta(request.t_s, index, stamp, None if det is None else self.history.at(det.stamp_s),
                            request.area_pct, request.centroid_offset, target,
                            None if self.truth is None else self.truth.score(index, part, target))
        await asyncio.to_thread(self.run.capture, part, frame.image, mask, meta)

    async def _watch(self) -> None:
        period = 1.0 / self.cfg.watch_hz
        while not self.done.is_set():
            now = self.now()
            tel = self.link.telemetry()
            if tel.has_position and tel.link_alive:
                self.history.add(tel.stamp_s - self.t0, tel.pose)  # the link stamps on time.monotonic
            self.guards.telemetry_received(tel.stamp_s)  # app/drivers/stream_guards.py: a stalled vehicle side
            busy = self.mission_thread.busy_since_s
            events, reason = self.watch.step(now, tel, None if self.last_out is None else self.last_out.state,
                                             None if busy is None else self._clock() - busy)
            for e in events:
                self.event(e)
            self.guards.bad_frames(now)
            hung = None if self.worker is None else self.worker.busy_s()
            if reason is None and hung is not None and hung > self.cfg.perception_hang_s:
                self.event({"t_s": now, "kind": "perception_hung", "busy_s": hung})
                reason = f"perception hung for {hung:.1f} s"
            if reason is not None:
                self.emergency(reason)
            await asyncio.sleep(period)



def _outcome_of(mission) -> str:
    reason = getattr(mission, "abort_reason", None)
    return f"aborted: {reason}" if reason else "completed"


async def run_realtime(link, video, perception_factory, mission, camera: PinholeCamera, safety: SafetyFilter,
                       run, cfg: RunnerConfig = RunnerConfig(), truth: TruthMonitor | None = None,
                       status: StatusLine | None = None) -> dict:
    """Fly ``mission`` on a connected ``link`` and an open ``video``; write summary.json; return it.

    ``perception_factory``: a picklable zero-argument callable building a ``Perception`` in the
    worker process (None: no perception, the mission never sees a detection).
    """
    runner = RealtimeRunner(link, video, perception_factory, mission, camera, safety, run, cfg, truth, status)
    summary = await runner.run_mission()
    run.write_summary(summary)
    run.outcome = summary["outcome"]
    return summary
