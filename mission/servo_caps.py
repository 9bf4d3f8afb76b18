"""Speed caps of the image servo: the approach slows with the distance left, and stops at a depth floor.

Both act on the IBVS command of Part-IBVS (mission/behaviours.py ``_servo_mask``) before the
safety filter (control/safety.py), which clips again against the hull estimate.
"""

from __future__ import annotations

import numpy as np

from control.geometry import Pose
from control.types import VelocityBodyFrd

from .observation import MaskMeasurement
from .plan import ImageServoConfig, MaskTarget


def approach_capped(cmd: VelocityBodyFrd, m: MaskMeasurement, target: MaskTarget, depth_m: float,
                    c: ImageServoConfig) -> VelocityBodyFrd:
    """Cap the translational speed at ``gain * |Z (1 - sqrt(A / A*))|`` (at least the floor).

    The area feature's error is quadratic in the distance: far away the IBVS saturates and it
    brakes only in the last decimetres, too late for a drone with ~0.3 s of lag (measured: it
    hit a 1 % mirror it approached at 0.9 m/s). Since ``A ~ 1 / Z^2``, the distance left to the
    desired depth is ``Z (1 - sqrt(A / A*))``; the cap makes the approach decay exponentially in
    distance, whatever the part's size.
    """
    if c.approach_gain_per_s <= 0 or target.area_pct <= 0:
        return cmd
    left_m = abs(depth_m * (1.0 - np.sqrt(max(m.area_pct, 0.0) / target.area_pct)))
    return speed_capped(cmd, max(c.approach_min_speed_m_s, c.approach_gain_per_s * left_m))


def depth_floored(cmd: VelocityBodyFrd, T_world_cam: Pose, yaw_rad: float, depth_m: float,
                  c: ImageServoConfig) -> VelocityBodyFrd:
    """Remove the approach along the optical axis beyond ``gain * (Z - min_depth_m)`` (none at or
    inside the floor): the camera never closes on the target past ``min_depth_m``, whatever the
    mask says. Centring (across the axis) and moving away are untouched."""
    if c.min_depth_m <= 0:
        return cmd
    return approach_limited(cmd, T_world_cam, yaw_rad,
                            max(0.0, max(c.approach_gain_per_s, 1.0) * (depth_m - c.min_depth_m)))


def small_mask_held(cmd: VelocityBodyFrd, T_world_cam: Pose, yaw_rad: float, m: MaskMeasurement,
                    target: MaskTarget, depth_m: float, standoff_m: float, min_area_frac: float) -> VelocityBodyFrd:
    """No approach along the optical axis inside ``standoff_m`` of the part while its mask is under
    ``min_area_frac`` of the target area: a few pixels of a mirror the CNN does not segment, around
    which the drone crept 0.01-0.06 m/s into the real mirror (a held-out compact, lockstep CNN
    evaluation) since the hull there was ~0.15 m short. A real mask of the part grows as the
    drone closes in (a 1 % mirror taken at ~0.5 m is ~17 % of A* at 1.2 m); a stuck one is lost."""
    if min_area_frac <= 0 or depth_m >= standoff_m or m.area_pct >= min_area_frac * target.area_pct:
        return cmd
    return approach_limited(cmd, T_world_cam, yaw_rad, 0.0)


def approach_limited(cmd: VelocityBodyFrd, T_world_cam: Pose, yaw_rad: float, allowed_m_s: float) -> VelocityBodyFrd:
    """The command with its speed along the optical axis at most ``allowed_m_s`` (across it untouched)."""
    axis = T_world_cam.R[:, 2]
    v = cmd.to_ned(yaw_rad)
    toward = float(v @ axis)
    if toward <= allowed_m_s:
        return cmd
    return VelocityBodyFrd.from_ned(v - (toward - allowed_m_s) * axis, yaw_rad, cmd.yaw_rate_rad_s)


def speed_capped(cmd: VelocityBodyFrd, max_speed_m_s: float) -> VelocityBodyFrd:
    """The command with its translational speed scaled down to at most ``max_speed_m_s``."""
    v = cmd.as_array()
    speed = float(np.linalg.norm(v[:3]))
    if speed <= max_speed_m_s:
        return cmd
    v[:3] *= max_speed_m_s / speed
    return VelocityBodyFrd.from_array(v)
