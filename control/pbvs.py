"""Position-based visual servoing to a vantage pose over the 4 controllable DOF (paper, eq. 3-4).

The error is the current camera's pose relative to the desired one, ``T_c_c* = T_w_c^-1 T_w_c*``
(translation ``t`` and rotation vector ``theta u``); the camera twist that decays it
exponentially is ``v_c = lambda_v t``, ``w_c = lambda_w theta u`` in the current optical frame
(Chaumette & Hutchinson 2006, PBVS with the straight-line translation in ``F_c``). The drone
cannot roll or pitch its stabilised camera, so the twist is mapped to
``(forward, right, down, yaw_rate)`` by the least-squares inverse of ``J = J_cam_body4``
(exact whenever only yaw differs, as between two poses of a stabilised camera), then saturated
keeping its direction. Side changes go through :func:`ellipse_waypoints` (sec. 6.1): corners on
an ellipse around the car, adjacent sides only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Pose, rot_z, so3_log, wrap_angle
from .ibvs import Limits4, saturate
from .types import PoseNed, VelocityBodyFrd

# Heading of each side's vantage around the car, in the car frame (x to the headlights, y right):
# the angle of the drone's position seen from the car's centre.
SIDE_ANGLE_RAD = {"front": 0.0, "right": np.pi / 2, "back": np.pi, "left": -np.pi / 2}


@dataclass(frozen=True)
class PbvsGains:
    """Exponential-decay gains (1/s) of eq. 4 for the translation and the rotation."""

    linear: float = 0.8
    angular: float = 0.8

    def __post_init__(self):
        if self.linear <= 0 or self.angular <= 0:
            raise ValueError(f"PbvsGains: gains must be > 0 (got linear={self.linear}, angular={self.angular})")


def pbvs_error(T_world_cam: Pose, T_world_cam_desired: Pose) -> np.ndarray:
    """Eq. 3: ``(t, theta u)`` of ``T_c_c*``, the desired camera seen from the current one (6,)."""
    T_c_cd = T_world_cam.inverse() @ T_world_cam_desired
    return np.concatenate([T_c_cd.t, so3_log(T_c_cd.R)])


def pbvs_velocity(T_world_cam: Pose, T_world_cam_desired: Pose, gains: PbvsGains = PbvsGains(),
                  limits: Limits4 | None = Limits4(), J: np.ndarray | None = None) -> VelocityBodyFrd:
    """Eq. 4 over 4 DOF: the body command that moves the camera toward ``T_world_cam_desired``.

    ``J`` is :func:`control.ibvs.J_cam_body4` for the mount (required: it carries the tilt and
    the lever arm); the result is saturated by ``limits`` (None: not saturated).
    """
    if J is None:
        raise ValueError("pbvs_velocity: J (control.ibvs.J_cam_body4(tilt_rad, position_body_m)) is required")
    e = pbvs_error(T_world_cam, T_world_cam_desired)
    v_cam = np.concatenate([gains.linear * e[:3], gains.angular * e[3:]])
    v4, *_ = np.linalg.lstsq(np.asarray(J, dtype=float), v_cam, rcond=None)
    if limits is not None:
        v4 = saturate(v4, limits)
    return VelocityBodyFrd.from_array(v4)


def converged(T_world_cam: Pose, T_world_cam_desired: Pose, tol_m: float, tol_rad: float) -> bool:
    """Whether the camera is within ``tol_m`` and ``tol_rad`` of the desired pose."""
    e = pbvs_error(T_world_cam, T_world_cam_desired)
    return bool(np.linalg.norm(e[:3]) <= tol_m and np.linalg.norm(e[3:]) <= tol_rad)


def ellipse_point(center, semi_axes, yaw: float, angle_rad: float) -> PoseNed:
    """The point at ``angle_rad`` on an ellipse around ``center`` (north, east, down), facing it.

    ``angle_rad`` is the ellipse's parameter (``x = a cos t``, ``y = b sin t``); for a point
    seen from the centre at a bearing use :func:`ellipse_angle`.

    ``semi_axes = (a, b)`` lie along the ellipse's own x (rotated by ``yaw`` from north, e.g. the
    car's heading) and y; angle 0 is in front (+x), pi/2 on the right (+y).
    """
    c = np.asarray(center, dtype=float)
    a, b = (float(v) for v in semi_axes)
    p = c + rot_z(yaw) @ np.array([a * np.cos(angle_rad), b * np.sin(angle_rad), 0.0])
    heading = float(np.arctan2(c[1] - p[1], c[0] - p[0]))
    return PoseNed(float(p[0]), float(p[1]), float(p[2]), heading)


def ellipse_angle(point, center, semi_axes, yaw: float) -> float:
    """The ellipse angle (the parameter of :func:`ellipse_point`, not the polar angle) of a point's
    direction from ``center``: ``atan2(y / b, x / a)`` in the ellipse's frame."""
    q = rot_z(yaw).T @ (np.asarray(point, dtype=float) - np.asarray(center, dtype=float))
    a, b = (float(v) for v in semi_axes)
    return float(np.arctan2(q[1] / b, q[0] / a))


def ellipse_waypoints(center, semi_axes, yaw: float, from_angle: float, to_angle: float,
                      step: float = np.pi / 8) -> list[PoseNed]:
    """Waypoints on the ellipse from ``from_angle`` to ``to_angle`` the short way, ``step`` apart at most.

    Both ends are included. The move must be to an adjacent side or corner (at most a quarter
    turn, sec. 6.1): crossing to the opposite side raises, since the car is in the way.
    """
    a, b = (float(v) for v in semi_axes)
    if a <= 0 or b <= 0:
        raise ValueError(f"ellipse_waypoints: semi_axes must be > 0 (got {semi_axes})")
    if step <= 0:
        raise ValueError(f"ellipse_waypoints: step must be > 0 (got {step})")
    delta = float(wrap_angle(to_angle - from_angle))
    if abs(delta) > np.pi / 2 + 1e-9:
        raise ValueError(f"ellipse_waypoints: {np.degrees(delta):.1f} deg is more than a quarter turn; "
                         "visit adjacent sides only (go through the side in between)")
    n = max(1, int(np.ceil(abs(delta) / step - 1e-9)))
    return [ellipse_point(center, (a, b), yaw, from_angle + delta * k / n) for k in range(n + 1)]
