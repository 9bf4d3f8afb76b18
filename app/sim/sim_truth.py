"""The ground truth of a simulated real-time run: the runner's ``TruthMonitor`` (app/drivers/runner_parts.py).

A real flight knows only its odometry; a simulated one can also know where the drone truly was, how
close it came to the car, whether it hit it and how well each capture truly framed its part. That truth
never steers the flight: the runner joins it into the log and the scores only.

- :class:`SimTruth`: ``mavinspect sim``'s, from the simulator child's truth stream (sitl/render/truth_stream.py,
  read at ``MONITOR_RATE_HZ`` by ``app.sim.oracle_truth.StreamTruth``) and its events file;
- :class:`FollowTruth`: ``mavinspect fly --truth``'s, through a real autopilot's SITL and ``sim follow
  --truth`` (the same stream, rendered in the autopilot's local frame).

Both find a frame's truth the same way (the truth frame of that index, or the newest one) and score a
capture alike; they differ in the pose's frame, the clearance and whose collision events they read.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from config import CameraConfig
from control.geometry import PinholeCamera, rot_z
from control.types import PoseNed

MONITOR_RATE_HZ = 10.0  # the truth monitor's rate (poses, clearance, scoring); the oracle takes every frame
MAX_SCORE_FRAMES_APART = 3


class SimTruth:
    """``app.drivers.runner_parts.TruthMonitor`` from the simulator: the truth stream and the events file.

    Poses: the true camera pose of a frame, back to the body through the mount (heading of the
    optical axis; the stabilised mount's lever arm rotated by it), in the odometry's local frame
    (origin = the first true position, as ``sitl.physics.odometry``). Clearance as ``SimWorld.clearance_m``.
    """

    def __init__(self, stream, car_model, camera_cfg: CameraConfig, drone_radius_m: float,
                 camera: PinholeCamera, category, events_path: Path):
        self.stream, self.car, self.camera_cfg = stream, car_model, camera_cfg
        self.radius_m, self.camera, self.category = drone_radius_m, camera, category
        self.events_path, self._offset = events_path, 0
        self.origin_m: np.ndarray | None = None

    def _body(self, T) -> tuple[np.ndarray, float]:
        T = np.asarray(T, float)
        z = T[:3, 2]
        yaw = float(np.arctan2(z[1], z[0]))
        return T[:3, 3] - rot_z(yaw) @ np.asarray(self.camera_cfg.position_body_m, float), yaw

    def _camera_at(self, frame_index, newest_if_missing: bool):
        """(received truth frames, T_world_cam of ``frame_index`` or the newest frame when None), or (.., None)."""
        received = self.stream.received()
        if not received:
            return received, None
        T = self.stream.T_world_cam(received[-1][0] if frame_index is None else frame_index)
        if T is None and newest_if_missing:
            T = self.stream.T_world_cam(received[-1][0])
        return received, T

    def pose_and_clearance(self, frame_index):
        received, T = self._camera_at(frame_index, newest_if_missing=True)
        if T is None:
            return None, None
        p, yaw = self._body(T)
        if self.origin_m is None:
            first = self.stream.T_world_cam(received[0][0])
            self.origin_m = self._body(first if first is not None else T)[0]
        local = p - self.origin_m
        clearance = float(self.car.distance_to_hull_m(p) - self.radius_m)
        return PoseNed(float(local[0]), float(local[1]), float(local[2]), yaw), clearance

    def score(self, frame_index: int, part: str, area_target_pct: float) -> dict | None:
        """The part's true area and offset in the truth frame nearest to the capture frame (this
        client asks for ``MONITOR_RATE_HZ`` only; the capture hovers, so a frame or two apart agree)."""
        from app.sim.scoring import score_labels

        received = self.stream.received()
        if not received:
            return None
        nearest = min(received, key=lambda r: abs(r[0] - frame_index))[0]
        if abs(nearest - frame_index) > MAX_SCORE_FRAMES_APART:
            return None
        gt = self.stream.truth(nearest, 0.0)
        if gt is None:
            return None
        return {**score_labels(gt.instance_labels, self.category.instance_id(part), part, area_target_pct,
                               self.camera).as_dict(), "truth_frame_index": nearest}

    def pop_events(self) -> list[dict]:
        if not self.events_path.exists():
            return []
        with open(self.events_path) as fh:
            fh.seek(self._offset)
            text = fh.read()
        complete = text[:text.rfind("\n") + 1]
        self._offset += len(complete.encode())
        return [json.loads(line) for line in complete.splitlines() if line.strip()]


class FollowTruth(SimTruth):
    """``app.drivers.runner_parts.TruthMonitor`` of a flight through a real autopilot's SITL with ``sim follow --truth``.

    The follower renders each frame in the autopilot's local NED frame, the frame of the odometry the
    app reads: so the truth pose is that frame's camera pose back to the body (no origin shift). The
    score is the same as the simulator's; the clearance stays with the follower; its collision events
    come from ``events_path`` (``sim follow --events``), and without one the run does not count them.
    """

    def __init__(self, stream, camera_cfg: CameraConfig, camera: PinholeCamera, category,
                 events_path: Path | None = None):
        super().__init__(stream, None, camera_cfg, 0.0, camera, category,
                         Path(events_path) if events_path else Path("/nonexistent"))
        self.counts_collisions = events_path is not None
        if self.events_path.exists():  # a long-running follower's file: only what happens from now on
            self._offset = self.events_path.stat().st_size
        self.origin_m = np.zeros(3)

    def pose_and_clearance(self, frame_index):
        _, T = self._camera_at(frame_index, newest_if_missing=False)
        if T is None:
            return None, None
        p, yaw = self._body(T)
        return PoseNed(float(p[0]), float(p[1]), float(p[2]), yaw), None
