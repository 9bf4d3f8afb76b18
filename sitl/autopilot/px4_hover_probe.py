"""How well PX4 SIH holds and follows a velocity: the figures behind ``sitl.autopilot.px4_build``'s SITL parameters.

``python -m sitl.autopilot.px4_hover_probe [--hover-s 30] [--px4-defaults] [--param NAME=VALUE ...]``
starts PX4 SIH alone (no camera, no car), takes off through the app's ``MavsdkLink``, holds a zero
body-velocity setpoint in offboard for ``--hover-s`` seconds, flies a forward step (``--step-m-s``
for ``--step-s``), lands, and prints, over the hold
(its first 5 s left out), the rms of 1 s averages of: the TRUE horizontal velocity (SIH's ground
truth, HIL_STATE_QUATERNION on the ground-station port), PX4's own estimate (LOCAL_POSITION_NED) and
their difference. A drone that holds its setpoint has all three near 0; with PX4's EKF2 defaults SIH's
drone wanders at ~0.3 m/s while the estimate reads < 0.1. ``--px4-defaults`` starts PX4 without the
project's SITL parameters; ``--param`` sets others (``PX4_PARAM_<name>``, applied at boot). For the
step: how long the TRUE speed along the heading takes to reach 90 % of the command, and its mean over
the step's second half.
Needs the build (``MAVINSPECT_PX4_SITL`` or ``../shared/autopilots/px4-sih``) and the ports free.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

SETTLE_S = 5.0  # left out of the hold: offboard's first seconds after the take-off's hover
AVERAGE_S = 1.0
STREAM_HZ = 50.0


class TruthReader:
    """A thread on PX4's ground-station port: (monotonic time, truth vN, vE, estimate vN, vE) rows."""

    def __init__(self, url: str):
        from pymavlink import mavutil

        self._mavutil = mavutil
        self.mav = mavutil.mavlink_connection(url, source_system=250)
        self.rows: list[tuple[float, float, float, float, float]] = []
        self._truth: tuple[float, float] | None = None
        self._stop = threading.Event()
        self._asked = False
        self.thread = threading.Thread(target=self._run, name="px4-truth", daemon=True)

    def start(self) -> "TruthReader":
        self.thread.start()
        return self

    def _ask_streams(self, target) -> None:
        m = self._mavutil.mavlink
        for msg_id in (m.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            self.mav.mav.command_long_send(*target, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                           int(1e6 / STREAM_HZ), 0, 0, 0, 0, 0)

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            msg = self.mav.recv_match(blocking=True, timeout=0.2)
            now = time.monotonic()
            if msg is not None and not self._asked and msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self._ask_streams((msg.get_srcSystem(), 1))
                self._asked = True
            if self._asked and now >= next_beat:  # PX4 keeps streaming to a ground station it hears from
                m = self._mavutil.mavlink
                self.mav.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
                next_beat = now + 1.0
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HIL_STATE_QUATERNION":
                self._truth = (msg.vx / 100.0, msg.vy / 100.0)
            elif kind == "LOCAL_POSITION_NED" and self._truth is not None:
                self.rows.append((now, *self._truth, msg.vx, msg.vy))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.mav.close()


def _window(rows, start_s: float, end_s: float) -> np.ndarray:
    """The (N, 5) rows received in [start_s, end_s)."""
    return np.array([r for r in rows if start_s <= r[0] < end_s], dtype=float).reshape(-1, 5)


def hold_figures(rows, start_s: float, end_s: float) -> dict[str, float]:
    """rms over [start_s, end_s) of 1 s averages: truth N/E, estimate N/E, truth minus estimate N/E (m/s)."""
    data = _window(rows, start_s, end_s)
    edges = np.arange(start_s, end_s - AVERAGE_S + 1e-9, AVERAGE_S)
    means = [data[(data[:, 0] >= a) & (data[:, 0] < a + AVERAGE_S), 1:].mean(0) for a in edges]
    means = np.array([m for m in means if np.all(np.isfinite(m))]).reshape(-1, 4)
    if not len(means):
        raise RuntimeError("no truth/estimate pairs during the hold (PX4 sent no HIL_STATE_QUATERNION?)")
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    return {"truth_n": rms(means[:, 0]), "truth_e": rms(means[:, 1]), "estimate_n": rms(means[:, 2]),
            "estimate_e": rms(means[:, 3]), "error_n": rms(means[:, 0] - means[:, 2]),
            "error_e": rms(means[:, 1] - means[:, 3]), "seconds": float(len(means) * AVERAGE_S)}


def step_figures(rows, start_s: float, end_s: float, yaw_rad: float, speed_m_s: float) -> dict[str, float]:
    """The true velocity along the heading ``yaw_rad`` during a forward step to ``speed_m_s`` from
    ``start_s``: seconds to 90 % of it (inf: never), and its mean over the step's second half."""
    data = _window(rows, start_s, end_s)
    along = data[:, 1] * math.cos(yaw_rad) + data[:, 2] * math.sin(yaw_rad)
    reached = np.flatnonzero(along >= 0.9 * speed_m_s)
    half = data[:, 0] >= (start_s + end_s) / 2
    return {"rise_90_s": float(data[reached[0], 0] - start_s) if len(reached) else math.inf,
            "second_half_mean": float(along[half].mean()) if half.any() else math.nan}


async def fly_hold(hover_s: float, step_m_s: float = 0.0, step_s: float = 0.0) -> tuple[float, float, float, float]:
    """Take off, hold zero velocity, fly the step, land: (the hold's scored start, its end = the step's
    start, the step's end, the heading at the step's start), on time.monotonic()."""
    from app.links.link_mavsdk import MavsdkLink
    from app.links.links import LinkFlightMode
    from control.types import VelocityBodyFrd
    from sitl.autopilot.autopilot_builds import OFFBOARD_PORT

    link = MavsdkLink(f"udpin://0.0.0.0:{OFFBOARD_PORT}")
    await link.connect(timeout_s=30)
    try:
        home = link.telemetry().pose.down_m
        await link.arm()
        await link.takeoff()
        if not await link.wait_for(lambda t: home - t.pose.down_m > 2.0 and t.flight_mode == LinkFlightMode.HOLD, 60):
            raise RuntimeError("PX4 did not take off and hold")
        await link.send_velocity_body(VelocityBodyFrd.zero())
        await link.start_offboard()
        if not await link.wait_for(lambda t: t.flight_mode == LinkFlightMode.OFFBOARD, 10):
            raise RuntimeError("PX4 did not enter offboard")
        start = time.monotonic()
        while time.monotonic() - start < hover_s:
            await link.send_velocity_body(VelocityBodyFrd.zero())
            await asyncio.sleep(0.05)
        end = time.monotonic()
        yaw = link.telemetry().pose.yaw_rad
        while time.monotonic() - end < step_s:
            await link.send_velocity_body(VelocityBodyFrd(step_m_s, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.05)
        step_end = time.monotonic()
        await link.send_velocity_body(VelocityBodyFrd.zero())
        await link.stop_offboard()
        await link.land()
        await link.wait_for(lambda t: not t.armed, 60)
        return start + SETTLE_S, end, step_end, yaw
    finally:
        await link.close()


def parse_params(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise SystemExit(f"--param {item!r}: expected NAME=NUMBER, e.g. EKF2_GYR_NOISE=0.15")
    return out


def main(argv: list[str] | None = None) -> int:
    from sitl.autopilot.autopilot_builds import GCS_PORT, locate
    from sitl.autopilot.px4_build import SIH_ESTIMATOR_PARAMS, Px4Sitl

    parser = argparse.ArgumentParser(prog="python -m sitl.autopilot.px4_hover_probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("--hover-s", type=float, default=30.0, help="zero-velocity hold in offboard (default 30)")
    parser.add_argument("--px4-defaults", action="store_true", help="without the project's SITL parameters")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="another PX4 parameter")
    parser.add_argument("--step-m-s", type=float, default=0.3, help="then a forward step at this speed (default 0.3)")
    parser.add_argument("--step-s", type=float, default=8.0, help="for this long (default 8; 0: no step)")
    parser.add_argument("--dir", help="PX4's workdir (default: a temporary folder)")
    args = parser.parse_args(argv)
    if args.hover_s <= SETTLE_S + 2 * AVERAGE_S:
        parser.error(f"--hover-s must exceed {SETTLE_S + 2 * AVERAGE_S:g} s")
    folder, why = locate("px4-sih")
    if folder is None:
        print(f"px4_hover_probe: {why}", file=sys.stderr)
        return 2
    params = {} if args.px4_defaults else dict(SIH_ESTIMATOR_PARAMS)
    params.update(parse_params(args.param))
    workdir = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="px4-hover-")) / "px4"
    px4 = Px4Sitl(folder, workdir, params)
    reader = None
    try:
        px4.start()
        reader = TruthReader(f"udpin:0.0.0.0:{GCS_PORT}").start()
        start, end, step_end, yaw = asyncio.run(fly_hold(args.hover_s, args.step_m_s, args.step_s))
        fig = hold_figures(reader.rows, start, end)
        step = step_figures(reader.rows, end, step_end, yaw, args.step_m_s) if args.step_s > 0 else None
    finally:
        if reader is not None:
            reader.close()
        px4.stop()
    shown = ", ".join(f"{k}={v:g}" for k, v in sorted(params.items())) or "PX4's defaults"
    print(f"PX4 SIH zero-velocity hold, {fig['seconds']:.0f} s ({shown}); rms of {AVERAGE_S:g} s averages, N / E m/s:")
    print(f"  true velocity      {fig['truth_n']:.3f} / {fig['truth_e']:.3f}")
    print(f"  PX4's estimate     {fig['estimate_n']:.3f} / {fig['estimate_e']:.3f}")
    print(f"  truth - estimate   {fig['error_n']:.3f} / {fig['error_e']:.3f}   (PX4 log: {workdir / 'log'})")
    if step is not None:
        print(f"forward step to {args.step_m_s:g} m/s for {args.step_s:g} s: true speed along the heading reaches 90 % "
              f"in {step['rise_90_s']:.2f} s, {step['second_half_mean']:.3f} m/s over its second half")
    return 0 if all(math.isfinite(v) for v in fig.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
