"""Commands and poses passed between the mission, the control laws and the vehicle link.

The frame is in the type (as MAVSDK's ``VelocityBodyYawspeed``): a
``VelocityBodyFrd`` is forward/right/down of the heading plus a yaw rate, the
4 DOF an under-actuated multirotor takes in offboard mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Pose, rot_z, wrap_angle


@dataclass(frozen=True)
class VelocityBodyFrd:
    """Velocity setpoint in the yaw-rotated body frame (PX4's MAV_FRAME_BODY_NED)."""

    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @staticmethod
    def zero() -> "VelocityBodyFrd":
        return VelocityBodyFrd()

    @staticmethod
    def from_array(v) -> "VelocityBodyFrd":
        f, r, d, w = (float(x) for x in v)
        return VelocityBodyFrd(f, r, d, w)

    def as_array(self) -> np.ndarray:
        return np.array([self.forward_m_s, self.right_m_s, self.down_m_s, self.yaw_rate_rad_s])

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.as_array()[:3]))

    def to_ned(self, yaw_rad: float) -> np.ndarray:
        """The linear part as a NED velocity for a vehicle heading ``yaw_rad``."""
        return rot_z(yaw_rad) @ self.as_array()[:3]

    @staticmethod
    def from_ned(v_ned, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> "VelocityBodyFrd":
        f, r, d = rot_z(yaw_rad).T @ np.asarray(v_ned, dtype=float)
        return VelocityBodyFrd(float(f), float(r), float(d), float(yaw_rate_rad_s))


@dataclass(frozen=True)
class PoseNed:
    """A 4-DOF pose in the local NED world: position and heading (roll/pitch are the autopilot's)."""

    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float

    @property
    def position_m(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m, self.down_m])

    def as_pose(self) -> Pose:
        return Pose.from_yaw(self.yaw_rad, self.position_m)

    @staticmethod
    def from_pose(T_world_body: Pose) -> "PoseNed":
        n, e, d = (float(x) for x in T_world_body.t)
        return PoseNed(n, e, d, float(wrap_angle(T_world_body.yaw)))
