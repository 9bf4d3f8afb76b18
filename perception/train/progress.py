"""A training progress bar on stderr: steps, rate, ETA and the running loss.

Redrawn in place on a terminal (at most 10 times a second); on a pipe or a file
one line every 10 % of the epoch, so logs stay short.
"""

from __future__ import annotations

import math
import sys
import time


class TrainProgress:
    def __init__(self, total: int, label: str, enabled: bool = True, stream=None, width: int = 24):
        self.total, self.label, self.enabled, self.width = max(total, 1), label, enabled, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done, self.t0, self._last_draw, self._last_decile = 0, time.perf_counter(), 0.0, -1
        self.loss = math.nan

    def update(self, loss: float, n: int = 1) -> None:
        self.done += n
        self.loss = loss
        if not self.enabled:
            return
        now = time.perf_counter()
        decile = 10 * self.done // self.total
        if self.tty and (now - self._last_draw > 0.1 or self.done >= self.total):
            self.stream.write("\r" + self.line(now))
            self._last_draw = now
        elif not self.tty and decile != self._last_decile:
            self.stream.write(self.line(now) + "\n")
            self._last_decile = decile
        self.stream.flush()

    def line(self, now: float) -> str:
        frac = min(self.done / self.total, 1.0)
        elapsed = now - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        eta_s = f"{eta:.0f}s" if math.isfinite(eta) else "?"
        bar = "#" * int(self.width * frac) + " " * (self.width - int(self.width * frac))
        return (f"{self.label} {100 * frac:3.0f}% |{bar}| {self.done}/{self.total} "
                f"{rate:.2f} it/s eta {eta_s} loss {self.loss:.4f}")

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
