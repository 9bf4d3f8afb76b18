"""The re-estimation stays off the mission tick (mission/jobs.py): the tick only starts it, the tick
JOB_DELAY_TICKS later takes it, and where it ran never changes what the mission does."""

from __future__ import annotations

import threading

import numpy as np

from mission.jobs import JOB_DELAY_TICKS, InlineJobs, ThreadJobs
from test_mission_reestimate import bench_with_views


class HeldJobs:
    """Jobs computed only when taken; the mission ticks at which each was started and taken."""

    def __init__(self, mission_of):
        self.mission_of, self.started_at, self.taken_at = mission_of, [], []

    def start(self, fn):
        self.started_at.append(self.mission_of().ticks)
        jobs = self

        class Held:
            def result(self):
                jobs.taken_at.append(jobs.mission_of().ticks)
                return fn()
        return Held()


def refine_bench(make_jobs):
    """The bench of test_mission_reestimate.py, refining every second; ``make_jobs(bench)``: its jobs."""
    b, views = bench_with_views(refine_every_s=1.0, refine_spacing_m=0.1, refine_min_views=3,
                                reestimate_min_parallax_deg=0.0)
    b.mission.car.jobs = make_jobs(b)
    return b, views


def test_a_tick_starts_the_refine_and_the_tick_JOB_DELAY_TICKS_later_takes_it():
    b, views = refine_bench(lambda bench: HeldJobs(lambda: bench.mission))
    held = b.mission.car.jobs
    b.run_to_state("SIDE_PBVS")
    while not held.started_at:
        solved_before = len(views.calls)
        b.tick()
        assert len(views.calls) == solved_before  # no tick solves: the job is only started
    b.run_until(lambda o: bool(b.events("reinduced")), max_s=60.0)
    assert held.taken_at[0] - held.started_at[0] == JOB_DELAY_TICKS
    assert views.calls and min(views.calls) >= 3  # solved when taken, from the snapshot's sightings


def test_at_most_one_reestimation_is_in_flight():
    b, _ = refine_bench(lambda bench: HeldJobs(lambda: bench.mission))
    held = b.mission.car.jobs
    b.run_to_state("PART_IBVS", max_s=120.0)
    b.run_until(lambda o: b.time_s > 40.0, max_s=60.0)
    starts, takes = held.started_at, held.taken_at
    assert len(starts) >= 3
    assert all(t - s == JOB_DELAY_TICKS for s, t in zip(starts, takes))
    assert all(nxt >= t for t, nxt in zip(takes, starts[1:]))  # the next starts only once the last was taken


def test_the_thread_worker_solves_off_the_ticking_thread_and_changes_nothing():
    threads = []

    def record(views):
        call = views.__call__

        def wrapped(*args):
            threads.append(threading.current_thread())
            return call(*args)
        return wrapped

    runs = []
    for jobs in (InlineJobs(), ThreadJobs()):
        b, views = refine_bench(lambda bench: jobs)
        b.mission.car.ctl = _with_views(b.mission.car.ctl, record(views))
        threads.clear()
        b.run_to_state("PART_IBVS", max_s=120.0)
        b.run_until(lambda o: b.time_s > 30.0, max_s=60.0)
        runs.append(b)
        if isinstance(jobs, ThreadJobs):
            assert threads and threading.current_thread() not in threads
            assert jobs.started >= 2
    inline, threaded = runs
    assert [o.state for o in inline.outputs] == [o.state for o in threaded.outputs]
    assert all((a.command is None and b.command is None)
               or np.array_equal(a.command.as_array(), b.command.as_array())
               for a, b in zip(inline.outputs, threaded.outputs))
    assert ([(e.time_s, e.kind, e.data) for e in inline.events("reinduced")]
            == [(e.time_s, e.kind, e.data) for e in threaded.events("reinduced")])


def _with_views(ctl, triangulate_views):
    import dataclasses
    return dataclasses.replace(ctl, triangulate_views=triangulate_views)


class SlowJobs(ThreadJobs):
    """A real-time worker whose every job is done only ``slow_ticks`` mission ticks after it is due."""

    def __init__(self, mission_of, slow_ticks: int):
        super().__init__(wait_late=False)
        self.mission_of, self.slow_ticks, self.started_at, self.taken_at = mission_of, slow_ticks, [], []

    def start(self, fn):
        jobs, due = self, self.mission_of().ticks + JOB_DELAY_TICKS + self.slow_ticks

        class Slow:
            def done(self):
                return jobs.mission_of().ticks >= due

            def result(self):
                jobs.taken_at.append(jobs.mission_of().ticks)
                return fn()
        self.started_at.append(self.mission_of().ticks)
        return Slow()


def test_in_real_time_a_late_job_is_taken_when_done_and_the_replay_takes_it_there():
    """``ThreadJobs(wait_late=False)``: a job not done at its due tick is left for the first tick it is
    done at (the tick never waits: the watchdog), the output says which ticks took one, and
    ``RecordedTakes`` on those ticks gives the same mission again, step for step."""
    from mission.jobs import RecordedTakes

    b, _ = refine_bench(lambda bench: SlowJobs(lambda: bench.mission, slow_ticks=7))
    slow = b.mission.car.jobs
    b.run_to_state("PART_IBVS", max_s=120.0)
    b.run_until(lambda o: b.time_s > 30.0, max_s=60.0)
    assert len(slow.taken_at) >= 2 and slow.deferred >= 7 * len(slow.taken_at) - 7
    assert all(t - s == JOB_DELAY_TICKS + 7 for s, t in zip(slow.started_at, slow.taken_at))
    took = [i + 1 for i, o in enumerate(b.outputs) if o.job_taken]
    assert took == slow.taken_at
    again, _ = refine_bench(lambda bench: RecordedTakes(took))
    while len(again.outputs) < len(b.outputs):
        again.tick()
    assert [o.state for o in again.outputs] == [o.state for o in b.outputs]
    assert [o.job_taken for o in again.outputs] == [o.job_taken for o in b.outputs]
    assert all((x.command is None and y.command is None) or np.array_equal(x.command.as_array(), y.command.as_array())
               for x, y in zip(again.outputs, b.outputs))
    waited, _ = refine_bench(lambda bench: InlineJobs())  # taken at the due tick: another mission
    while len(waited.outputs) < len(b.outputs):
        waited.tick()
    assert [i + 1 for i, o in enumerate(waited.outputs) if o.job_taken] != took
