"""Camera-follow: our car scene rendered from another autopilot's reported pose.

A real PX4 SITL (e.g. SIH, which has no camera) flies; this module listens to
its MAVLink as a ground station does and renders the car scene (the car
standing at ``car_at`` in that autopilot's local NED frame) from the drone
camera's pose, and serves the frames as MJPEG over HTTP at the camera rate.
The app then flies the real autopilot with MAVSDK and sees the car through
this stream, exactly as with the built-in simulator.

The pose rendered is the simulator's ground truth when the autopilot sends it
(PX4: HIL_STATE_QUATERNION, placed in the local frame by GPS_GLOBAL_ORIGIN), as
the built-in simulator renders its camera at the true pose while the app flies
on odometry; otherwise the autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE /
ATTITUDE_QUATERNION), the pose the app's odometry reads (sitl/follow/follow_pose.py
folds the messages into that pose).

Collisions come from the same pose: the drone's collision sphere
(``DroneConfig.radius_m``) against the car's convex hull
(``CarModel.distance_to_hull_m``), checked on every position message, logged
and reported as ``SimEvent("collision")`` when the sphere enters the hull.

Frames are stamped with the autopilot's ``time_boot_ms`` of its newest estimate
message, so a client can pair them with that autopilot's telemetry.

With ``truth_port`` it also serves the ground truth of each published frame as
``sim serve --truth`` does (sitl/render/truth_stream.py: instance labels, keypoints and
the camera pose it was rendered from, under the video stream's frame index), so
``mavinspect fly --truth URL --perception oracle`` flies through a real autopilot
with ground-truth perception and scores its captures. With ``frames_log`` it
writes one JSON line per published frame (index, stamp, the pose it shows, when
that pose arrived and when the frame was published, on ``time.monotonic``), to
measure what the app pairs each frame with against what was rendered.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from pymavlink import mavutil  # noqa: E402

from config import CameraConfig, DroneConfig, SimConfig, VideoConfig, WorldConfig  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam  # noqa: E402

from sitl.cars.car import build_car, load_car  # noqa: E402
from sitl.follow.follow_pose import POSE_MESSAGES, PoseTracker, ReportedPose  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402
from sitl.mavlink.signals import stop_on_signals  # noqa: E402
from sitl.types import SimEvent  # noqa: E402
from sitl.video.video_server import MjpegServer  # noqa: E402

log = logging.getLogger(__name__)

GCS_HEARTBEAT_PERIOD_S = 1.0
# Telemetry asked of the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL), as QGroundControl does.
POSE_STREAM_HZ = 50.0
# A pose older than this (receive time) is reported once as stale; frames keep the last pose.
STALE_POSE_S = 1.0


@dataclass(frozen=True)
class FollowResult:
    frames_published: int
    pose_messages: int
    collisions: tuple[SimEvent, ...]
    min_clearance_m: float  # sphere-to-hull, over every reported position (inf if none)


def open_mavlink(url: str, source_system: int = 255, source_component: int = 190):
    """A pymavlink connection speaking MAVLink 2 (as PX4 does) with ArduPilot's superset dialect.

    pymavlink picks its wire version from the ``MAVLINK20`` variable when a
    dialect is set, so it is set here (process-wide, as pymavlink's own tools do).
    Ids 255/190 are a ground station's (QGroundControl uses 255/190 too).
    """
    os.environ.setdefault("MAVLINK20", "1")
    return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                      dialect="ardupilotmega")


class CameraFollower:
    """The follow loop's state: MAVLink listener, car scene, renderer, MJPEG server.

    Construction opens the MAVLink connection and starts the video server (so
    :attr:`video_url` is known); :meth:`run` reads MAVLink on a thread of its own
    (:meth:`read_mavlink`) and renders on the calling thread (it owns the GL
    context), each frame from the newest pose, until ``stop_event`` is set.
    """

    def __init__(self, mavlink_url: str, car: str, car_at: tuple[float, float, float],
                 video: VideoConfig, camera: CameraConfig, world: WorldConfig | None = None,
                 drone_radius_m: float = DroneConfig().radius_m,
                 on_event: Callable[[SimEvent], None] | None = None, seed: int = 0,
                 truth_port: int | None = None, frames_log: Path | str | None = None):
        north, east, yaw_deg = (float(v) for v in car_at)
        self.camera_cfg = camera
        self.camera = PinholeCamera.from_config(camera)
        self.car = build_car(load_car(car))
        # the scene `sim serve --seed` renders: its ground (and clutter) drawn first from default_rng(seed)
        self.scene = build_scene(self.car, (north, east, math.radians(yaw_deg)), world, self.camera,
                                 np.random.default_rng(seed))
        self.T_car_world = self.scene.T_world_car.inverse()
        self.drone_radius_m = float(drone_radius_m)
        self.on_event = on_event or (lambda event: None)
        self.tracker = PoseTracker()
        self.collisions: list[SimEvent] = []
        self.min_clearance_m = math.inf
        self._inside = False
        self._autopilot: tuple[int, int] | None = None  # (system, component) we follow
        self._next_heartbeat_s = 0.0
        self._pose_rx_s = 0.0  # time.monotonic() at the newest pose message
        self._lock = threading.Lock()  # the reader thread's state (tracker, collisions) against the renderer's
        try:
            self.mav = open_mavlink(mavlink_url)
        except Exception as exc:  # noqa: BLE001 (pymavlink raises many kinds)
            raise OSError(f"follow: cannot open MAVLink {mavlink_url!r}: {exc}") from None
        self.mavlink_url = mavlink_url
        self.truth = None  # sitl.render.truth_stream.TruthServer, when asked for
        self._frames_log = None
        try:
            self.server = MjpegServer.from_config(video).start()
            if truth_port is not None:
                from sitl.render.truth_stream import TruthServer

                self.truth = TruthServer(video.host, truth_port).start()
            if frames_log is not None:
                self._frames_log = open(frames_log, "a", buffering=1)
        except BaseException:
            self.close()
            raise

    @property
    def video_url(self) -> str:
        return self.server.url

    @property
    def truth_url(self) -> str | None:
        return None if self.truth is None else self.truth.url

    # --- MAVLink ---------------------------------------------------------------------------

    def read_mavlink(self, stop: threading.Event) -> None:
        """Handle every MAVLink message as it comes until ``stop`` is set (the reader thread's loop).

        Reading has its own thread so that it never waits behind rendering: a render loop that also
        read the socket between frames stopped reading whenever a frame took longer than the camera
        period (a busy machine), PX4's ground-station stream piled up in the socket, and the frames
        showed poses 15-40 s old while the app paired them with its newest odometry.
        """
        while not stop.is_set():
            msg = self.mav.recv_match(blocking=True, timeout=0.05)
            with self._lock:
                if msg is not None:
                    self._handle(msg)
                self._heartbeat_if_due()

    def newest_pose(self) -> tuple[ReportedPose | None, int]:
        """(the newest reported pose or None, the pose messages taken so far), read together."""
        with self._lock:
            return self.tracker.pose(self._pose_rx_s), self.tracker.messages

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and self._autopilot is None and msg.type != mavutil.mavlink.MAV_TYPE_GCS \
                and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
            self._autopilot = src
            log.info("follow: autopilot %d/%d found on %s", *src, self.mavlink_url)
            self._request_pose_streams()
        if self._autopilot is not None and src != self._autopilot:
            return
        if kind in POSE_MESSAGES:
            self._pose_rx_s = time.monotonic()
        had_truth = self.tracker.has_truth
        if self.tracker.update(msg):
            self._check_collision()
        if self.tracker.has_truth != had_truth:
            log.info("follow: rendering the %s pose", "simulator's true" if self.tracker.has_truth
                     else "autopilot's estimated")

    def _request_pose_streams(self) -> None:
        interval_us = int(1e6 / POSE_STREAM_HZ)
        for name in POSE_MESSAGES:
            msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
            self.mav.mav.command_long_send(self._autopilot[0], self._autopilot[1],
                                           mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           msg_id, interval_us, 0, 0, 0, 0, 0)

    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if self._autopilot is None or now < self._next_heartbeat_s:
            return  # udpin learns where to send from the first packet received
        self.mav.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                    0, 0, mavutil.mavlink.MAV_STATE_ACTIVE)
        if self.tracker.origin is None:  # the local frame's origin, for the truth (PX4 answers once it has one)
            self.mav.mav.command_long_send(self._autopilot[0], self._autopilot[1],
                                           mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                           mavutil.mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        self._next_heartbeat_s = now + GCS_HEARTBEAT_PERIOD_S

    # --- collisions --------------------------------------------------------------------------

    def clearance_m(self, position_m: np.ndarray) -> float:
        """Distance from the drone's sphere at ``position_m`` (NED) to the car's hull; < 0: touching."""
        return float(self.car.distance_to_hull_m(self.T_car_world @ position_m)) - self.drone_radius_m

    def _check_collision(self) -> None:
        p = self.tracker.render_position_m
        clearance = self.clearance_m(p)
        self.min_clearance_m = min(self.min_clearance_m, clearance)
        inside = clearance < 0.0
        if inside and not self._inside:
            event = SimEvent(self.tracker.time_s, "collision", {
                "position_m": np.round(p, 3).tolist(), "penetration_m": round(-clearance, 3),
                "source": "follow"})
            self.collisions.append(event)
            log.warning("follow: collision with the car at t=%.2f s, NED %s, %.2f m deep",
                        event.time_s, event.detail["position_m"], -clearance)
            self.on_event(event)
        self._inside = inside

    # --- the loop ----------------------------------------------------------------------------

    def T_world_cam(self, pose: ReportedPose) -> Pose:
        c = self.camera_cfg
        return T_world_cam(pose.T_world_body, math.radians(c.tilt_deg), c.position_body_m,
                           stabilised=(c.mount == "stabilised"))

    def run(self, stop_event: threading.Event, duration_s: float | None = None) -> FollowResult:
        """Render and publish at ``camera.rate_hz`` until ``stop_event`` (or ``duration_s``)."""
        from sitl.render.render import SceneRenderer  # the GL context belongs to this thread

        period_s = 1.0 / self.camera_cfg.rate_hz
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        last_rx_messages, last_rx_s, warned_stale = 0, time.monotonic(), False
        reader_stop = threading.Event()
        reader = threading.Thread(target=self.read_mavlink, args=(reader_stop,), name="follow-mavlink", daemon=True)
        reader.start()
        try:
            with SceneRenderer(self.scene, self.camera) as renderer:
                data = self.scene.make_data()
                next_frame_s = time.monotonic()
                while not stop_event.is_set() and time.monotonic() < t_end:
                    stop_event.wait(max(0.0, next_frame_s - time.monotonic()))
                    next_frame_s = max(next_frame_s + period_s, time.monotonic())
                    now = time.monotonic()
                    pose, messages = self.newest_pose()  # the pose at this frame's time: the newest one
                    if messages != last_rx_messages:
                        last_rx_messages, last_rx_s, warned_stale = messages, now, False
                    elif now - last_rx_s > STALE_POSE_S and not warned_stale:
                        log.warning("follow: no pose from %s for %.1f s", self.mavlink_url, now - last_rx_s)
                        warned_stale = True
                    if pose is not None and not stop_event.is_set():
                        self._publish(renderer, data, pose)
        finally:
            reader_stop.set()
            reader.join(2.0)
        with self._lock:
            return FollowResult(self.server.frames_published, self.tracker.messages, tuple(self.collisions),
                                self.min_clearance_m)

    def _publish(self, renderer, data, pose: ReportedPose) -> None:
        """Render the frame of ``pose``, publish it, and its log line and truth when asked for."""
        T = self.T_world_cam(pose)
        rgb = renderer.render(data, T, what=("rgb",)).rgb
        encoded = self.server.publish(rgb, pose.time_s)
        if self._frames_log is not None:
            b = pose.T_world_body
            roll, pitch = math.atan2(b.R[2, 1], b.R[2, 2]), -math.asin(max(-1.0, min(1.0, b.R[2, 0])))
            e = pose.T_estimate if pose.T_estimate is not None else b
            self._frames_log.write(json.dumps({
                "index": encoded.index, "stamp_s": round(pose.time_s, 6), "source": pose.source,
                "body_ned": [round(float(v), 4) for v in b.t], "yaw_rad": round(float(b.yaw), 5),
                "estimate_ned": [round(float(v), 4) for v in e.t], "estimate_yaw_rad": round(float(e.yaw), 5),
                "roll_rad": round(roll, 5), "pitch_rad": round(pitch, 5),
                "pose_received_s": round(pose.received_s, 6), "published_s": round(time.monotonic(), 6),
                "cam_ned": [round(float(v), 4) for v in T.t]}) + "\n")
        # the truth last: its render takes longer than the log line, which then follows its frame closely
        if self.truth is not None and self.truth.wants(pose.time_s):
            from sitl.render.truth_stream import render_truth

            world = SimpleNamespace(renderer=renderer, data=data, scene=self.scene)
            self.truth.publish(encoded.index, pose.time_s, *render_truth(world, T), T)

    def close(self) -> None:
        if getattr(self, "server", None) is not None:
            self.server.stop()
        if self.truth is not None:
            self.truth.stop()
        if self._frames_log is not None:
            self._frames_log.close()
            self._frames_log = None
        self.mav.close()


def run_follow(mavlink_url: str, car: str, car_at: tuple[float, float, float], video: VideoConfig,
               camera: CameraConfig, stop_event: threading.Event, *, world: WorldConfig | None = None,
               drone_radius_m: float = DroneConfig().radius_m, duration_s: float | None = None,
               on_event: Callable[[SimEvent], None] | None = None,
               on_ready: Callable[[CameraFollower], None] | None = None, seed: int = 0,
               truth_port: int | None = None, frames_log: Path | str | None = None) -> FollowResult:
    """Camera-follow until ``stop_event`` is set: listen on ``mavlink_url`` (pymavlink URL,
    e.g. ``udpin:0.0.0.0:14550``), serve the car scene at ``video`` (MJPEG over HTTP).

    ``car_at`` is (north_m, east_m, yaw_deg) of the car in the autopilot's local
    NED frame. ``on_ready(follower)`` runs once the server is up (its URL is known). ``seed``: the
    scene's ground colours (and clutter), the same scene as the built-in simulator's with that seed.
    ``truth_port``: also serve each frame's ground truth there (0: a free port); ``frames_log``: a JSON
    line per published frame (:class:`CameraFollower`).
    """
    follower = CameraFollower(mavlink_url, car, car_at, video, camera, world, drone_radius_m, on_event, seed,
                              truth_port, frames_log)
    try:
        if on_ready is not None:
            on_ready(follower)
        return follower.run(stop_event, duration_s)
    finally:
        follower.close()


def event_line(event: SimEvent) -> str:
    """One ``--events`` line, as ``sim serve --events`` writes them (``time_s``: the autopilot's seconds)."""
    return json.dumps({"time_s": round(event.time_s, 4), "kind": event.kind, **event.detail}) + "\n"


def follow_main(mavlink_url: str, car: str, car_at, sim_cfg: SimConfig, args=None) -> int:
    """Entry point of ``mavinspect sim follow``; ``car_at`` is (north_m, east_m, yaw_deg)."""
    video = sim_cfg.video
    if getattr(args, "video_port", None) is not None:
        video = replace(video, port=args.video_port)
    stop = threading.Event()
    events_path = getattr(args, "events", None)
    events_file = open(events_path, "a", buffering=1) if events_path else None

    def _event(event: SimEvent) -> None:  # called on the reader thread
        if events_file is not None:
            events_file.write(event_line(event))

    def _ready(f: CameraFollower) -> None:
        print(f"mavinspect follow: listening for MAVLink on {mavlink_url}; car {car!r} at N {car_at[0]:g} "
              f"E {car_at[1]:g} yaw {car_at[2]:g} deg")
        print(f"  video (MJPEG over HTTP): {f.video_url}")
        if f.truth_url is not None:
            print(f"  ground truth (labels PNG + keypoints JSON): {f.truth_url}")
        print("  Ctrl-C to stop", flush=True)

    try:
        with stop_on_signals(stop):
            result = run_follow(mavlink_url, car, car_at, video, sim_cfg.camera, stop, world=sim_cfg.world,
                                drone_radius_m=sim_cfg.drone.radius_m,
                                duration_s=getattr(args, "duration", None), on_event=_event, on_ready=_ready,
                                seed=int(getattr(args, "seed", 0) or 0), truth_port=getattr(args, "truth", None),
                                frames_log=getattr(args, "frames_log", None))
    finally:
        if events_file is not None:
            events_file.close()
    print(f"mavinspect follow: {result.frames_published} frames, {result.pose_messages} pose messages, "
          f"{len(result.collisions)} collisions, min clearance {result.min_clearance_m:.2f} m", flush=True)
    return 0
