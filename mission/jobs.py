"""The mission's background work: a pure computation started at one tick, taken a fixed number of ticks later.

The car's re-estimation (mission/car_estimate.py: every keypoint re-triangulated from all its
sightings, the template fitted again) costs tens of milliseconds of CPU, and several times that on
a loaded machine: on the tick's critical path it delayed the command past the real-time runner's
0.3 s watchdog (app/drivers/setpoints.py). So a tick only *starts* it, on a snapshot of its inputs, and
the tick ``JOB_DELAY_TICKS`` later *takes* its result. Invariants:

- the computation is a pure function of the snapshot (its own random generator included), so
  its result does not depend on when or on which thread it ran;
- the result is taken at the same tick in every driver (lockstep, real time, replay): a worker
  that has not finished by then is waited for (``late`` counts those waits), never skipped;
- so the choice of :class:`ThreadJobs` (a worker thread, the default) or :class:`InlineJobs`
  (computed when taken) changes only where the CPU time is spent, never the mission's commands.

Except in real time: there a tick must not wait, or the command stream stops behind the worker and
the runner's 0.3 s watchdog zeroes it (PX4 SIH flights on this 2-core machine, PX4, ``sim follow`` and
the app sharing it: 22 jobs late in one sedan flight, the waiting ticks 0.3-0.74 s apart, 5 watchdog
trips). ``ThreadJobs(wait_late=False)`` (``mavinspect sim`` and ``fly``) takes a job at the first tick
at or after its due tick at which it is done (``deferred`` counts the ticks it was put off); the
mission then logs the tick it took each job at (``ticks.jsonl`` ``job_taken``), and a replay takes
them at those ticks (:class:`RecordedTakes`), so a real-time run still replays exactly.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable, Protocol

JOB_DELAY_TICKS = 10  # 0.5 s at the 20 Hz tick (app/drivers/tick_core.py TICK_HZ); below the 1 s refine period


class JobHandle(Protocol):
    def result(self) -> Any: ...


class Jobs(Protocol):
    """Where a started job is computed: ``start(fn)`` returns a handle whose ``result()`` is ``fn()``;
    ``ready(handle, tick)``: whether the mission takes it at ``tick`` (its due tick or later), else at
    a later tick (a Jobs without ``ready`` is always ready: the due tick waits)."""

    def start(self, fn: Callable[[], Any]) -> JobHandle: ...


class _Lazy:
    def __init__(self, fn: Callable[[], Any]):
        self._fn, self._done, self._value = fn, False, None

    def result(self) -> Any:
        if not self._done:
            self._value, self._done, self._fn = self._fn(), True, None
        return self._value


class InlineJobs:
    """Computes a job on the thread that takes it, when it is taken."""

    def start(self, fn: Callable[[], Any]) -> JobHandle:
        return _Lazy(fn)


class ThreadJobs:
    """Computes jobs in order on one worker thread, from the moment they are started.

    ``wait_late``: a job not done at its due tick is waited for (True: lockstep, the same commands
    whatever the thread's speed), or taken at the first later tick at which it is done (False: real
    time, where a tick must not wait)."""

    def __init__(self, wait_late: bool = True):
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self.wait_late = wait_late
        self.started = 0
        self.late = 0  # jobs still running when taken (the taking tick waited for them)
        self.deferred = 0  # ticks at which a due job was not done and was left for a later tick

    def ready(self, handle: "_Counted", tick: int) -> bool:
        if self.wait_late or handle.done():
            return True
        self.deferred += 1
        return False

    def start(self, fn: Callable[[], Any]) -> JobHandle:
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mission-job")
            self.started += 1
            return _Counted(self._pool.submit(fn), self)


class _Counted:
    def __init__(self, future: Future, jobs: ThreadJobs):
        self._future, self._jobs = future, jobs

    def result(self) -> Any:
        if not self._future.done():
            self._jobs.late += 1
        return self._future.result()

    def done(self) -> bool:
        return self._future.done()


class RecordedTakes(InlineJobs):
    """A replay's jobs: computed when taken, and taken at the mission ticks a recording logged
    (``ticks.jsonl`` ``job_taken``: a real-time run takes a job when it is done); a recording that
    logged none (one from before, or a lockstep run) takes each at its due tick."""

    def __init__(self, take_ticks):
        self.take_ticks = frozenset(int(t) for t in take_ticks)

    def ready(self, handle: JobHandle, tick: int) -> bool:
        return not self.take_ticks or tick in self.take_ticks


_SHARED: ThreadJobs | None = None


def shared_thread_jobs() -> ThreadJobs:
    """The process's one job worker (missions in one process take turns on it; each result is the same)."""
    global _SHARED
    if _SHARED is None:
        _SHARED = ThreadJobs()
    return _SHARED
