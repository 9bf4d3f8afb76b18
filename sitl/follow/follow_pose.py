"""The pose camera-follow renders from (sitl/follow/follow.py): an autopilot's MAVLink folded into the drone's pose.

:class:`PoseTracker` is pure (no I/O, no clock of its own): it takes the messages the follower's reader
thread receives and says where the drone is. The pose is the simulator's ground truth when the
autopilot sends it (PX4: HIL_STATE_QUATERNION, placed in the local frame by GPS_GLOBAL_ORIGIN), as the
built-in simulator renders its camera at the true pose while the app flies on odometry; otherwise the
autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE / ATTITUDE_QUATERNION), the pose the app's odometry
reads. Which messages carry a pose, and how long the truth counts as keeping up, are here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.geometry import Pose, euler_to_R, quat_to_R

ESTIMATE_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION")
# A simulator's true state: PX4 (SIH, Gazebo) streams its ground truth as HIL_STATE_QUATERNION when asked.
TRUTH_MESSAGES = ("HIL_STATE_QUATERNION",)
POSE_MESSAGES = ESTIMATE_MESSAGES + TRUTH_MESSAGES
# The truth is used while it keeps up: after this many estimate messages without a truth message, the
# estimate is rendered again (~0.3 s at the asked rates).
TRUTH_STALE_MESSAGES = 50
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class ReportedPose:
    """The drone's pose to render: body FRD in the autopilot's local NED frame, at its boot time.

    ``source`` "truth" is the simulator's true pose (where a real camera would be), "estimate" the
    autopilot's own estimate (LOCAL_POSITION_NED + ATTITUDE), which the app's odometry also reads.
    """

    time_s: float  # autopilot time_boot_ms / 1000 of its newest estimate message
    T_world_body: Pose
    received_s: float  # time.monotonic() at receipt
    source: str = "estimate"
    T_estimate: Pose | None = None  # the estimate at the same moment (for the frames log)


def global_to_local_ned(lat_deg: float, lon_deg: float, alt_m: float, origin) -> np.ndarray:
    """(lat, lon, alt) to NED metres from ``origin`` (lat_deg, lon_deg, alt_m): a local tangent plane,
    within millimetres of PX4's own projection over the tens of metres a car inspection spans."""
    lat0, lon0, alt0 = origin
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return np.array([north, east, -(alt_m - alt0)], dtype=float)


class PoseTracker:
    """Folds MAVLink messages into the newest pose (pure: no I/O, no clock of its own).

    The autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE / ATTITUDE_QUATERNION) always; a simulator's
    ground truth (HIL_STATE_QUATERNION, put in the local frame by GPS_GLOBAL_ORIGIN, the origin of the
    estimate's frame) when it sends one. :meth:`pose` gives the truth while it keeps up: the built-in
    simulator renders its camera at the true pose too, while the app flies on the estimate. PX4 SIH's
    estimate is 0.1 m off the truth at the median and 0.5 m at worst (its velocity by 0.25 m/s rms),
    and a camera rendered there moved with the estimator's corrections, not with the drone.
    """

    def __init__(self):
        self.position_m: np.ndarray | None = None  # the estimate
        self.R_world_body = np.eye(3)
        self.time_s = 0.0
        self.messages = 0
        self.origin: tuple[float, float, float] | None = None  # (lat_deg, lon_deg, alt_m) of the local frame
        self._truth_global: tuple[float, float, float] | None = None
        self.truth_R_world_body = np.eye(3)
        self._estimates_since_truth = math.inf

    @property
    def truth_position_m(self) -> np.ndarray | None:
        if self._truth_global is None or self.origin is None:
            return None
        return global_to_local_ned(*self._truth_global, self.origin)

    @property
    def has_truth(self) -> bool:
        return self.truth_position_m is not None and self._estimates_since_truth <= TRUTH_STALE_MESSAGES

    @property
    def render_position_m(self) -> np.ndarray | None:
        """Where the drone is for the camera and collisions: the truth while it keeps up, else the estimate."""
        return self.truth_position_m if self.has_truth else self.position_m

    def update(self, msg) -> bool:
        """Take one message; True when it changed the rendered position (a collision check is due)."""
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            self.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            return False
        if kind == "HIL_STATE_QUATERNION":
            self._truth_global = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            self.truth_R_world_body = quat_to_R(tuple(msg.attitude_quaternion))
            self._estimates_since_truth = 0
            self.messages += 1
            return self.has_truth
        if kind == "LOCAL_POSITION_NED":
            self.position_m = np.array([msg.x, msg.y, msg.z], dtype=float)
        elif kind == "ATTITUDE":
            self.R_world_body = euler_to_R(msg.roll, msg.pitch, msg.yaw)
        elif kind == "ATTITUDE_QUATERNION":
            self.R_world_body = quat_to_R((msg.q1, msg.q2, msg.q3, msg.q4))
        else:
            return False
        self.messages += 1
        self._estimates_since_truth += 1
        self.time_s = max(self.time_s, msg.time_boot_ms / 1000.0)  # PX4 sends HIL_STATE_QUATERNION with time 0
        return kind == "LOCAL_POSITION_NED" and not self.has_truth

    def pose(self, received_s: float) -> ReportedPose | None:
        if self.position_m is None:
            return None
        estimate = Pose(self.R_world_body, self.position_m)
        if self.has_truth:
            return ReportedPose(self.time_s, Pose(self.truth_R_world_body, self.truth_position_m), received_s,
                                "truth", estimate)
        return ReportedPose(self.time_s, estimate, received_s, "estimate", estimate)
