"""Odometry as a cheap drone's EKF/VIO reports it: truth + random-walk drift + white noise.

Position:  p_est(t) = (p_true(t) - p_origin) + d(t) + n,  d a Wiener process with
           std(d(t)) = ``position_drift_m_per_sqrt_s * sqrt(t)`` per axis, n ~ N(0, position_noise_m^2).
Yaw:       psi_est = psi_true + w(t) + n_psi, the same model in degrees of the config.
Velocity:  v_est = v_true + N(0, velocity_noise_m_s^2).
Roll and pitch are reported true (an IMU observes gravity); body rates are the gyro, true.

The origin (EKF origin) is the first true position seen, i.e. the take-off
point (home): drift starts at zero there. Truth stays with the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from config import OdometryConfig
from control.geometry import rot_z, wrap_angle, yaw_of

from sitl.types import VehicleState


@dataclass(frozen=True)
class OdometryEstimate:
    """The vehicle's own estimate, local NED relative to the EKF origin (home)."""

    time_s: float
    position_m: np.ndarray  # (3,) NED
    velocity_m_s: np.ndarray  # (3,) NED
    yaw_rad: float
    R_world_body: np.ndarray  # (3, 3): true roll/pitch, estimated yaw
    angular_velocity_body_rad_s: np.ndarray  # (3,) FRD

    def as_state(self) -> VehicleState:
        """The estimate as a :class:`VehicleState`, for the cascade (which flies on it)."""
        return VehicleState(self.position_m, self.velocity_m_s, self.R_world_body,
                            self.angular_velocity_body_rad_s)


class Odometry:
    """Seeded drift + noise model of local position and yaw (see module docstring)."""

    def __init__(self, cfg: OdometryConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.origin_m: np.ndarray | None = None
        self.drift_m = np.zeros(3)
        self.yaw_drift_rad = 0.0
        self._last_s: float | None = None
        self.last: OdometryEstimate | None = None

    def update(self, now_s: float, truth: VehicleState) -> OdometryEstimate:
        """Advance the drift to ``now_s`` and return the estimate of ``truth``."""
        c = self.cfg
        if self.origin_m is None:
            self.origin_m = np.array(truth.position_m, dtype=float)
            self._last_s = now_s
        dt = now_s - self._last_s
        if dt < 0:
            raise ValueError(f"odometry time went backwards: {now_s} after {self._last_s}")
        self._last_s = now_s
        if dt > 0:
            sq = math.sqrt(dt)
            self.drift_m = self.drift_m + self.rng.normal(0.0, c.position_drift_m_per_sqrt_s * sq, 3)
            self.yaw_drift_rad += float(self.rng.normal(0.0, math.radians(c.yaw_drift_deg_per_sqrt_s) * sq))
        noise = self.rng.normal(0.0, 1.0, 7)
        p = truth.position_m - self.origin_m + self.drift_m + c.position_noise_m * noise[0:3]
        v = truth.velocity_m_s + c.velocity_noise_m_s * noise[3:6]
        d_yaw = self.yaw_drift_rad + math.radians(c.yaw_noise_deg) * noise[6]
        R_est = rot_z(d_yaw) @ truth.R_world_body  # rotate about world down: only yaw changes
        yaw = float(wrap_angle(yaw_of(truth.R_world_body) + d_yaw))
        self.last = OdometryEstimate(now_s, p, v, yaw, R_est,
                                     np.array(truth.angular_velocity_body_rad_s, dtype=float))
        return self.last

    def truth_to_local(self, p_true_ned) -> np.ndarray:
        """A true world position in the odometry's local frame, without drift (for scoring)."""
        origin = np.zeros(3) if self.origin_m is None else self.origin_m
        return np.asarray(p_true_ned, dtype=float) - origin
