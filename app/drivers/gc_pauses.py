"""The cyclic garbage collector's pauses in a real-time flight, measured for its summary.

A collection holds the GIL while it walks the objects of its generations, so it stops every thread
of the process at once: the setpoint stream, the watcher and the mission thread would stall
together. :class:`GcPauses` records every collection's duration per generation (``gc.callbacks``);
the runner reports them in summary.json ``gc_pauses`` so that a stalled flight shows whether the
collector was the cause.

Measured (real time, `mavinspect sim --car suv_a --seed 6` with a front-only mission, oracle, load
average 9-16 on the 2 cores): 11 generation-0 and 1 generation-1 collection in the whole flight,
the longest 1.2 ms, no full collection, while the setpoint stream's longest gap was 492 ms and the
watchdog tripped 5 times. The flight's stalls are not the collector's; a ``gc.freeze()`` before
take-off (one full collection of the ~56 k start-up objects: 213 ms at that load) bought nothing
and was not kept.
"""

from __future__ import annotations

import gc
import time


class GcPauses:
    """Collections and their longest pause per generation while started (a context manager too)."""

    def __init__(self, clock=time.perf_counter):
        self._clock = clock
        self._began: float | None = None
        self.count = [0, 0, 0]
        self.max_s = [0.0, 0.0, 0.0]
        self.total_s = 0.0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._began = self._clock()
            return
        if self._began is None:
            return
        took, self._began = self._clock() - self._began, None
        g = min(int(info.get("generation", 2)), 2)
        self.count[g] += 1
        self.max_s[g] = max(self.max_s[g], took)
        self.total_s += took

    def start(self) -> "GcPauses":
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)
        return self

    def stop(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def __enter__(self) -> "GcPauses":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def as_dict(self) -> dict:
        """For summary.json: collections per generation, the longest pause of each and in all (ms)."""
        return {"collections": list(self.count), "max_ms": [round(1000 * m, 2) for m in self.max_s],
                "longest_ms": round(1000 * max(self.max_s), 2), "total_ms": round(1000 * self.total_s, 1)}
