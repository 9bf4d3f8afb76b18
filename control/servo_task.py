"""A servo task in the spirit of ViSP's ``vpServo``: a control law and the typed constraints on its command.

:class:`ServoTask` holds the law (features -> velocity: ``control.ibvs.servo_command`` bound to its
features, desired values, gain and saturation by mission/wiring.py) and, in order, the constraints
that Part-IBVS and Side-IBVS put on the law's command before the mission's speed limits and the
safety filter:

- :class:`ApproachCap`: the translational speed at most ``gain * |Z (1 - sqrt(A / A*))|`` (the
  distance left to the desired depth, since ``A ~ 1 / Z^2``): the approach decays exponentially in
  distance whatever the part's size, where the area error alone brakes only in the last decimetres;
- :class:`SpeedCap`: the translational speed at most a constant;
- :class:`DepthFloor`: no approach along the optical axis beyond ``gain * (Z - min_depth_m)``: the
  camera never closes on the target past ``min_depth_m``, whatever the mask says;
- :class:`SmallMaskHold`: no approach along the optical axis inside ``standoff_m`` while the mask is
  under ``min_area_frac`` of the target (a few pixels of a part are not approached: a real mask
  grows as the drone closes in, a stuck one is lost).

:class:`ServoIntegral` adds integral action to the law's command before the constraints (so they cap
the sum): a PI law, for a disturbance a proportional one leaves as a standing error.

Each constraint reads a :class:`ServoContext` (the camera pose now, the measured and target areas,
the depths) and returns the constrained command; across the optical axis (centring) and away
from the target the command is untouched. :func:`cap_toward` is the one "speed toward a direction
at most ..." operation, shared with the safety filter (control/safety.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from .geometry import Pose
from .types import VelocityBodyFrd


def cap_toward(v: np.ndarray, direction: np.ndarray, allowed_m_s: float) -> np.ndarray:
    """``v`` with its component along the unit ``direction`` at most ``allowed_m_s`` (the rest untouched)."""
    toward = float(v @ direction)
    if toward <= allowed_m_s:
        return v
    return v - (toward - allowed_m_s) * direction


def approach_limited(cmd: VelocityBodyFrd, T_world_cam: Pose, yaw_rad: float, allowed_m_s: float) -> VelocityBodyFrd:
    """The command with its speed along the optical axis at most ``allowed_m_s`` (across it untouched)."""
    v = cmd.to_ned(yaw_rad)
    capped = cap_toward(v, T_world_cam.R[:, 2], allowed_m_s)
    if capped is v:
        return cmd
    return VelocityBodyFrd.from_ned(capped, yaw_rad, cmd.yaw_rate_rad_s)


def speed_capped(cmd: VelocityBodyFrd, max_speed_m_s: float) -> VelocityBodyFrd:
    """The command with its translational speed scaled down to at most ``max_speed_m_s``."""
    v = cmd.as_array()
    speed = float(np.linalg.norm(v[:3]))
    if speed <= max_speed_m_s:
        return cmd
    v[:3] *= max_speed_m_s / speed
    return VelocityBodyFrd.from_array(v)


@dataclass(frozen=True)
class ServoContext:
    """What the constraints read at one tick: the camera now (odometry), the vehicle's heading, the
    measured and desired mask areas (percent of the image), the depth the law used and the depth the
    floor checks (the nearer estimate of the target's)."""

    T_world_cam: Pose
    yaw_rad: float
    area_pct: float
    target_area_pct: float
    depth_m: float
    floor_depth_m: float


class Constraint(Protocol):
    def apply(self, cmd: VelocityBodyFrd, ctx: ServoContext) -> VelocityBodyFrd: ...


@dataclass(frozen=True)
class ApproachCap:
    gain_per_s: float
    min_speed_m_s: float

    def apply(self, cmd: VelocityBodyFrd, ctx: ServoContext) -> VelocityBodyFrd:
        if self.gain_per_s <= 0 or ctx.target_area_pct <= 0:
            return cmd
        left_m = abs(ctx.depth_m * (1.0 - np.sqrt(max(ctx.area_pct, 0.0) / ctx.target_area_pct)))
        return speed_capped(cmd, max(self.min_speed_m_s, self.gain_per_s * left_m))


@dataclass(frozen=True)
class SpeedCap:
    max_speed_m_s: float

    def apply(self, cmd: VelocityBodyFrd, ctx: ServoContext) -> VelocityBodyFrd:
        return speed_capped(cmd, self.max_speed_m_s)


@dataclass(frozen=True)
class DepthFloor:
    min_depth_m: float
    gain_per_s: float  # the approach speed allowed per metre left to the floor (at least 1 /s)

    def apply(self, cmd: VelocityBodyFrd, ctx: ServoContext) -> VelocityBodyFrd:
        if self.min_depth_m <= 0:
            return cmd
        allowed = max(0.0, max(self.gain_per_s, 1.0) * (ctx.floor_depth_m - self.min_depth_m))
        return approach_limited(cmd, ctx.T_world_cam, ctx.yaw_rad, allowed)


@dataclass(frozen=True)
class SmallMaskHold:
    standoff_m: float
    min_area_frac: float

    def apply(self, cmd: VelocityBodyFrd, ctx: ServoContext) -> VelocityBodyFrd:
        if (self.min_area_frac <= 0 or ctx.floor_depth_m >= self.standoff_m
                or ctx.area_pct >= self.min_area_frac * ctx.target_area_pct):
            return cmd
        return approach_limited(cmd, ctx.T_world_cam, ctx.yaw_rad, 0.0)


class ServoIntegral:
    """The law's translational command integrated in the world frame (NED) at ``gain_per_s``, each axis
    clamped to ``max_m_s`` (anti-windup); ``add`` returns the command plus the sum. The sum is the mission
    state's: a new state (a new part) starts from zero; ``reset`` when the target is lost."""

    def __init__(self, gain_per_s: float, max_m_s: float):
        self.gain_per_s, self.max_m_s = float(gain_per_s), float(max_m_s)
        self.sum_ned = np.zeros(3)
        self.last_s: float | None = None

    def add(self, cmd: VelocityBodyFrd, yaw_rad: float, t_s: float, max_dt_s: float = 0.2) -> VelocityBodyFrd:
        if self.gain_per_s <= 0:
            return cmd
        dt = 0.0 if self.last_s is None else min(max(t_s - self.last_s, 0.0), max_dt_s)
        self.last_s = t_s
        v = cmd.to_ned(yaw_rad)
        self.sum_ned = np.clip(self.sum_ned + self.gain_per_s * dt * v, -self.max_m_s, self.max_m_s)
        return VelocityBodyFrd.from_ned(v + self.sum_ned, yaw_rad, cmd.yaw_rate_rad_s)

    def reset(self) -> None:
        self.sum_ned[:] = 0.0
        self.last_s = None


@dataclass(frozen=True)
class ServoTask:
    """``law()`` -> the raw command; :meth:`command` applies the constraints to it, in order."""

    law: Callable[[], VelocityBodyFrd]
    constraints: tuple[Constraint, ...] = ()
    integral: ServoIntegral | None = None

    def command(self, ctx: ServoContext, t_s: float = 0.0) -> VelocityBodyFrd:
        cmd = self.law()
        if self.integral is not None:
            cmd = self.integral.add(cmd, ctx.yaw_rad, t_s)
        for c in self.constraints:
            cmd = c.apply(cmd, ctx)
        return cmd
