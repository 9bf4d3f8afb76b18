"""The evaluation's progress: a bar over runs with the running convergence and the time left.

Workers report each run's simulated time as it flies (:class:`RunTicker`, throttled to one message
per ``REPORT_EVERY_S`` simulated seconds or state change); :class:`Progress` turns those and the
finished runs into one line. On a terminal the line is redrawn in place (on stderr); elsewhere (CI,
a log file) a line is printed when a run finishes, so a log holds the whole history.

The time left is the simulated seconds still to fly over the measured rate at which the workers
fly them (simulated seconds per wall second, all workers together); a run still to fly counts as
the median mission time of the finished ones (``EXPECTED_RUN_S`` before any has finished).
"""

from __future__ import annotations

import statistics
import sys
import time

REPORT_EVERY_S = 5.0  # simulated seconds between a run's progress messages
EXPECTED_RUN_S = 150.0  # a run's simulated length before any run has finished
BAR_WIDTH = 24


class RunTicker:
    """In a worker: ``tick(t_s, state, captured)`` once per mission tick; sends ``(index, t_s, state, captured)``
    through ``send`` when REPORT_EVERY_S simulated seconds passed or the state changed."""

    def __init__(self, index: int, send):
        self.index, self.send = index, send
        self._last_t, self._last_state = -float("inf"), None

    def __call__(self, t_s: float, state: str, captured: int) -> None:
        if t_s - self._last_t >= REPORT_EVERY_S or state != self._last_state:
            self._last_t, self._last_state = t_s, state
            try:
                self.send((self.index, float(t_s), str(state), int(captured)))
            except Exception:  # noqa: BLE001 - progress is best effort; the run goes on
                pass


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    return f"{h}:{rem // 60:02d}:{rem % 60:02d}" if h else f"{rem // 60}:{rem % 60:02d}"


class Progress:
    """Runs finished, the running convergence and the time left, for ``total`` runs."""

    def __init__(self, total: int, labels: list[str], echo=print, stream=None, interactive: bool | None = None,
                 clock=time.perf_counter):
        self.total, self.labels, self.echo, self.clock = total, labels, echo, clock
        self.stream = sys.stderr if stream is None else stream
        self.interactive = (hasattr(self.stream, "isatty") and self.stream.isatty()) if interactive is None \
            else interactive
        self.t0 = clock()
        self.live: dict[int, tuple[float, str, int]] = {}  # index -> (sim t, state, captured)
        self.done: list[dict] = []
        self.converged = self.asked = self.crashed = 0
        self._drawn = False

    # --- inputs ------------------------------------------------------------------------------

    def update(self, message: tuple) -> None:
        index, t_s, state, captured = message
        self.live[index] = (t_s, state, captured)
        if self.interactive:
            self._draw()

    def finished(self, index: int, run: dict) -> None:
        self.live.pop(index, None)
        self.done.append(run)
        parts = run.get("parts", [])
        self.asked += len(parts)
        self.converged += sum(bool(p["converged"]) for p in parts)
        crashed = bool(run.get("error"))
        self.crashed += crashed
        label = self.labels[index]
        if crashed:
            self._print(f"  CRASHED {label}: {run['outcome']} (the other runs go on; traceback in summary.json)")
        else:
            conv = sum(bool(p["converged"]) for p in parts)
            self._print(f"  {label}: {conv}/{len(parts)} parts, {run['outcome']} | {self.line()}")
        if self.interactive:
            self._draw()

    # --- the line ----------------------------------------------------------------------------

    def seconds_left(self) -> float | None:
        elapsed = self.clock() - self.t0
        times = [r["mission_time_s"] for r in self.done if r.get("mission_time_s")]
        expected = statistics.median(times) if times else EXPECTED_RUN_S
        flown = sum(times) + sum(t for t, _, _ in self.live.values())
        if flown <= 0 or elapsed <= 0:
            return None
        rate = flown / elapsed
        still = sum(max(expected - t, 0.1 * expected) for t, _, _ in self.live.values())
        still += expected * max(self.total - len(self.done) - len(self.live), 0)
        return still / rate

    def line(self) -> str:
        n = len(self.done)
        filled = round(BAR_WIDTH * n / self.total) if self.total else BAR_WIDTH
        conv = f"{100 * self.converged / self.asked:.1f} % ({self.converged}/{self.asked} parts)" if self.asked \
            else "-"
        left = self.seconds_left()
        eta = "done" if n == self.total else (f"~{_clock(left)} left" if left is not None else "time left: -")
        crashed = f", {self.crashed} crashed" if self.crashed else ""
        return (f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {n}/{self.total} runs{crashed}, converged {conv}, "
                f"{_clock(self.clock() - self.t0)} elapsed, {eta}")

    def _draw(self) -> None:
        flying = ", ".join(f"{self.labels[i]} {s} {t:.0f}s" for i, (t, s, _) in sorted(self.live.items())[:3])
        text = self.line() + (f" | {flying}" if flying else "")
        width = 160
        self.stream.write("\r" + text[:width].ljust(width))
        self.stream.flush()
        self._drawn = True

    def _print(self, text: str) -> None:
        if self._drawn:
            self.stream.write("\r" + " " * 160 + "\r")
            self.stream.flush()
            self._drawn = False
        self.echo(text)

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
