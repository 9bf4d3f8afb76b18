"""The live one-line status of a flight on stderr, and the summary printed at its end.

On a terminal the line is rewritten in place (``\\r``) at most ``rate_hz`` times a second; into
a file or a pipe, a full line is written every ``pipe_period_s`` seconds instead, so logs stay readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def status_text(t_s: float, state: str, part: str | None, feature_error: float | None, speed_m_s: float,
                mode: str = "", battery_pct: float | None = None, extra: str = "") -> str:
    err = "-" if feature_error is None else f"{feature_error:.3f}"
    bat = "" if battery_pct is None or battery_pct != battery_pct else f" bat {battery_pct:.0f}%"
    return (f"t {t_s:6.1f} s  {state:<15} part {part or '-':<12} err {err:>6}  "
            f"speed {speed_m_s:4.2f} m/s  {mode}{bat}{('  ' + extra) if extra else ''}")


class StatusLine:
    def __init__(self, stream: TextIO | None = None, rate_hz: float = 4.0, pipe_period_s: float = 5.0,
                 clock=time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period_s = 1.0 / rate_hz if self.tty else pipe_period_s
        self._clock = clock
        self._next_s = 0.0
        self._width = 0
        self.lines = 0

    def update(self, text: str, force: bool = False) -> None:
        now = self._clock()
        if not force and now < self._next_s:
            return
        self._next_s = now + self.period_s
        if self.tty:
            pad = max(0, self._width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.lines += 1

    def done(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


def summary_text(summary: dict, run_dir) -> str:
    """A few human lines from ``summary.json`` (outcome, time, parts, collisions, setpoint gaps)."""
    if str(summary.get("outcome", "")).startswith("not flown"):  # one line: why, and where the record is
        return f"mavinspect: {summary['outcome']}; run folder {run_dir}"
    parts = summary.get("parts", [])
    ok = sum(1 for p in parts if p.get("converged"))
    lines = [f"mavinspect: {summary.get('outcome')} in {summary.get('duration_s', 0):.1f} s "
             f"(mission {summary.get('mission_time_s') or 0:.1f} s); parts converged {ok}/{len(parts)}; "
             f"collisions {summary.get('collisions')}; min clearance {_m(summary.get('min_clearance_m'))}; "
             f"setpoint gap p99 {_ms(summary.get('setpoint_gap_p99_ms'))}"]
    for p in parts:
        area = p.get("area_pct")
        lines.append(f"  {p['name']:<12} {'converged' if p.get('converged') else 'NOT converged':<14} "
                     f"A {'-' if area is None else f'{area:.2f}'} % (target {p['area_target_pct']:.2f} %) "
                     f"[{p.get('converged_source')}]")
    lines.append(f"  run folder: {run_dir}")
    return "\n".join(lines)


def _m(v) -> str:
    return "-" if v is None else f"{v:.2f} m"


def _ms(v) -> str:
    return "-" if v is None else f"{v:.1f} ms"
