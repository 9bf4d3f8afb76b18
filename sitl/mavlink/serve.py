"""``mavinspect sim serve``: the simulator as its own real-time process.

One thread runs physics, the autopilot, the camera and the MAVLink face in
simulation time kept in step with the wall clock; the MJPEG server sends the
newest frame from its own thread. SIGINT/SIGTERM stop it cleanly.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from config import SimConfig

from sitl.mavlink.signals import stop_on_signals
from sitl.video.video_faults import FaultFile, FaultyStream

log = logging.getLogger(__name__)

# Never run more than this much simulated time in one catch-up (a stalled machine
# slows the simulation down instead of making it jump).
MAX_CATCH_UP_S = 0.1
STATE_HZ = 10.0  # ``--state-log`` lines per wall-clock second


class RealTimeSim:
    """A SimWorld behind a MAVLink face and an MJPEG stream, paced by the wall clock."""

    def __init__(self, sim_cfg: SimConfig, car: str, start_ned_yaw_rad, seed: int = 0,
                 events_path: Path | None = None, truth_port: int | None = None,
                 faults_path: Path | None = None, state_path: Path | None = None):
        from sitl.mavlink.mavlink_face import MavlinkFace
        from sitl.video.video_server import MjpegServer
        from sitl.physics.world import SimWorld

        self.world = SimWorld(sim_cfg, car, start_ned_yaw_rad, seed=seed)
        self.video = MjpegServer(sim_cfg.video.host, sim_cfg.video.port, sim_cfg.video.jpeg_quality)
        self.video.start()
        try:
            self.face = MavlinkFace(self.world.port, sim_cfg.mavlink)
        except BaseException:
            self.video.stop()
            raise
        self.truth = None  # ground truth per published frame (sitl.render.truth_stream), when asked for
        if truth_port is not None:
            from sitl.render.truth_stream import TruthServer

            try:
                self.truth = TruthServer(sim_cfg.video.host, truth_port).start()
            except BaseException:
                self.face.close()
                self.video.stop()
                raise
        self.stop_event = threading.Event()
        self._events_file = open(events_path, "a", buffering=1) if events_path else None
        # Video faults to inject (sitl/video/video_faults.py, the real-time fault matrix) and the truth it judges by.
        self.faults = FaultFile(faults_path) if faults_path else None
        self.stream = FaultyStream(self.video, seed)
        self._state_file = open(state_path, "a", buffering=1) if state_path else None
        self._next_state_s = 0.0
        self.lag_s = 0.0  # how far simulation time fell behind the wall clock, at worst

    def run(self, duration_s: float | None = None) -> None:
        world, face = self.world, self.face
        dt = world.cfg.world.control_dt_s
        t0 = time.monotonic()
        try:
            while not self.stop_event.is_set():
                wall = time.monotonic() - t0
                if duration_s is not None and wall >= duration_s:
                    break
                face.poll(world.time_s)
                target = min(wall, world.time_s + MAX_CATCH_UP_S)
                world.advance_to(target)
                self.lag_s = max(self.lag_s, wall - world.time_s)
                fault = self.faults.poll() if self.faults is not None else None
                now = time.monotonic()
                for frame in world.poll_frames()[-1:] or [None]:
                    for encoded, item in self.stream.publish(None if frame is None else frame.rgb,
                                                             0.0 if frame is None else frame.stamp_s,
                                                             frame, fault, now):
                        self._publish_truth(encoded.index, item)
                face.send_due(world.time_s)
                self._log_events()
                self._log_state(now)
                sleep = world.time_s + dt - (time.monotonic() - t0)
                if sleep > 0:
                    time.sleep(min(sleep, dt))
        finally:
            self.close()

    def _publish_truth(self, index: int, frame) -> None:
        """Labels + keypoints of the frame just published, only while a truth client wants one."""
        if self.truth is not None and self.truth.wants(frame.stamp_s):
            from sitl.render.truth_stream import render_truth

            self.truth.publish(index, frame.stamp_s, *render_truth(self.world, frame.T_world_cam), frame.T_world_cam)

    def _log_state(self, now_s: float) -> None:
        """The truth at STATE_HZ (``--state-log``): what the fault matrix judges a real-time case by."""
        if self._state_file is None or now_s < self._next_state_s:
            return
        self._next_state_s = now_s + 1.0 / STATE_HZ
        v = self.world.vehicle
        ap = v.autopilot
        sp = getattr(ap, "_sp", None)
        hover = (sp is not None and sp.velocity_m_s is not None and not any(sp.velocity_m_s)
                 and not (sp.yaw_rate_rad_s or 0.0))
        truth = v.truth()
        self._state_file.write(json.dumps({
            "wall_s": round(now_s, 3), "time_s": round(self.world.time_s, 3), "mode": ap.mode.name,
            "armed": bool(ap.armed), "on_ground": bool(ap.on_ground), "hover_setpoint": bool(hover),
            "speed_m_s": round(float(np.linalg.norm(truth.velocity_m_s)), 3),
            "position_m": [round(float(x), 3) for x in truth.position_m],
            "clearance_m": round(float(self.world.clearance_m()), 3),
            "collisions": int(self.world.collision_count)}) + "\n")

    def _log_events(self) -> None:
        if self.faults is not None and self.faults.log and self._events_file:
            for record in self.faults.log:
                self._events_file.write(json.dumps({"time_s": round(self.world.time_s, 4), **record}) + "\n")
        if self.faults is not None:
            self.faults.log.clear()
        for event in self.world.pop_events():
            level = logging.WARNING if event.kind in ("collision", "failsafe") else logging.INFO
            log.log(level, "t=%.2f %s %s", event.time_s, event.kind, event.detail)
            if self._events_file:
                self._events_file.write(json.dumps({"time_s": round(event.time_s, 4), "kind": event.kind,
                                                    **event.detail}) + "\n")

    def close(self) -> None:
        self.face.close()
        self.video.stop()
        if self.truth is not None:
            self.truth.stop()
        if self._events_file:
            self._events_file.close()
            self._events_file = None
        if self._state_file:
            self._state_file.close()
            self._state_file = None


def _with_ports(cfg: SimConfig, args) -> SimConfig:
    mav, video = cfg.mavlink, cfg.video
    if getattr(args, "mavlink_port", None) is not None:
        mav = replace(mav, offboard_port=args.mavlink_port)
    if getattr(args, "gcs_port", None) is not None:
        mav = replace(mav, gcs_port=args.gcs_port)
    if getattr(args, "video_port", None) is not None:
        video = replace(video, port=args.video_port)
    return replace(cfg, mavlink=mav, video=video)


def serve(car: str, start, seed: int, sim_cfg: SimConfig, args=None) -> int:
    """Entry point of ``mavinspect sim serve``; ``start`` is (north_m, east_m, yaw_deg)."""
    import math

    if getattr(args, "nice", 0):
        os.nice(args.nice)  # before the simulator's threads start: they inherit it
    cfg = _with_ports(sim_cfg, args)
    north, east, yaw_deg = start
    sim = RealTimeSim(cfg, car, (north, east, math.radians(yaw_deg)), seed=seed,
                      events_path=Path(args.events) if getattr(args, "events", None) else None,
                      truth_port=getattr(args, "truth", None),
                      faults_path=Path(args.faults) if getattr(args, "faults", None) else None,
                      state_path=Path(args.state_log) if getattr(args, "state_log", None) else None)
    off_local, gcs_local = sim.face.local_ports.offboard, sim.face.local_ports.gcs
    print(f"mavinspect sim: car {car!r}, drone at N {north:g} E {east:g} yaw {yaw_deg:g} deg, seed {seed}")
    print(f"  MAVLink (offboard API): sending to udp {cfg.mavlink.host}:{cfg.mavlink.offboard_port} "
          f"from :{off_local}  -> MAVSDK: udpin://0.0.0.0:{cfg.mavlink.offboard_port}")
    print(f"  MAVLink (ground station): sending to udp {cfg.mavlink.host}:{cfg.mavlink.gcs_port} from :{gcs_local}")
    print(f"  video (MJPEG over HTTP): {sim.video.url}")
    if sim.truth is not None:
        print(f"  ground truth (labels PNG + keypoints JSON): {sim.truth.url}")
    print("  Ctrl-C to stop", flush=True)

    with stop_on_signals(sim.stop_event):
        sim.run(duration_s=getattr(args, "duration", None))
    print(f"mavinspect sim: stopped at t={sim.world.time_s:.1f} s, collisions {sim.world.collision_count}, "
          f"worst lag {sim.lag_s * 1000:.0f} ms", flush=True)
    return 0
