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

from config import SimConfig

from .signals import stop_on_signals

log = logging.getLogger(__name__)

# Never run more than this much simulated time in one catch-up (a stalled machine
# slows the simulation down instead of making it jump).
MAX_CATCH_UP_S = 0.1


class RealTimeSim:
    """A SimWorld behind a MAVLink face and an MJPEG stream, paced by the wall clock."""

    def __init__(self, sim_cfg: SimConfig, car: str, start_ned_yaw_rad, seed: int = 0,
                 events_path: Path | None = None, truth_port: int | None = None):
        from .mavlink_face import MavlinkFace
        from .video_server import MjpegServer
        from .world import SimWorld

        self.world = SimWorld(sim_cfg, car, start_ned_yaw_rad, seed=seed)
        self.video = MjpegServer(sim_cfg.video.host, sim_cfg.video.port, sim_cfg.video.jpeg_quality)
        self.video.start()
        try:
            self.face = MavlinkFace(self.world.port, sim_cfg.mavlink)
        except BaseException:
            self.video.stop()
            raise
        self.truth = None  # ground truth per published frame (sitl.truth_stream), when asked for
        if truth_port is not None:
            from .truth_stream import TruthServer

            try:
                self.truth = TruthServer(sim_cfg.video.host, truth_port).start()
            except BaseException:
                self.face.close()
                self.video.stop()
                raise
        self.stop_event = threading.Event()
        self._events_file = open(events_path, "a", buffering=1) if events_path else None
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
                for frame in world.poll_frames()[-1:]:
                    encoded = self.video.publish(frame.rgb, frame.stamp_s)
                    self._publish_truth(encoded.index, frame)
                face.send_due(world.time_s)
                self._log_events()
                sleep = world.time_s + dt - (time.monotonic() - t0)
                if sleep > 0:
                    time.sleep(min(sleep, dt))
        finally:
            self.close()

    def _publish_truth(self, index: int, frame) -> None:
        """Labels + keypoints of the frame just published, only while a truth client wants one."""
        if self.truth is not None and self.truth.wants(frame.stamp_s):
            from .truth_stream import render_truth

            self.truth.publish(index, frame.stamp_s, *render_truth(self.world, frame.T_world_cam), frame.T_world_cam)

    def _log_events(self) -> None:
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
                      truth_port=getattr(args, "truth", None))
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
