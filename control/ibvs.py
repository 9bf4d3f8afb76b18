"""Image-based visual servoing over the drone's 4 controllable DOF (paper, sec. 6.1 and 7.2).

The law is eq. 11, ``v = -lambda L+ (s - s*)``, solved over the 4 DOF the autopilot takes:
the camera twist (optical frame) is ``J @ (forward, right, down, yaw_rate)`` with
``J = J_cam_body4(tilt, position)`` (ViSP's ``cVe * eJe``), so the task matrix is
``L_4 = L_6 @ J`` (3x4) and the command is ``-lambda pinv(L_4) (s - s*)`` (minimum norm).

Default features (``DEFAULT_FEATURES``), chosen by measurement (``PYTHONPATH=. python
tests/integration/test_ibvs_pbvs.py``: kinematic loop, 640x480, fx 320, tilt 10 deg, a 0.33 m disc, A* = 10 %,
40 seeded random starts with the centroid up to 0.45 / 0.35 off and the area 1.5-5x too small,
gain 0.8, 1 m/s / 0.6 rad/s saturation, converged = |A - A*| <= 5 % and centroid within 0.02):

    features                depth x0.7         depth x1.3
    centroid+area classical 40/40, 4.85 s med  40/40, 3.05 s med
    centroid+area simplified40/40, 4.93 s      40/40, 3.10 s
    normalised (Tahri)      40/40, 6.35 s      40/40, 3.58 s   (Z* wrong by the same factor)

All converge along near-straight paths (path / displacement <= 1.003); centroid+area with the
classical matrix is fastest, so it is the default. Depth for ``L``: the distance to the part's
triangulated keypoint (reconstruction) or ``control.moments.depth_from_area`` from the area and
the part's size (the desired depth ``Z*`` from ``a*``); both survive a 30 % error (tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import PinholeCamera, Pose, R_body_cam, twist_transform
from .moments import MomentFeatures, NormalisedMomentFeatures
from .types import VelocityBodyFrd

FEATURE_SETS = ("centroid_area", "normalised")
DEFAULT_FEATURES = "centroid_area"

# (forward, right, down, yaw_rate) -> body twist (v_x, v_y, v_z, w_x, w_y, w_z) in FRD
SELECT_BODY4 = np.zeros((6, 4))
SELECT_BODY4[0, 0] = SELECT_BODY4[1, 1] = SELECT_BODY4[2, 2] = SELECT_BODY4[5, 3] = 1.0


def J_cam_body4(tilt_rad: float, position_body_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(6, 4) map from a 4-DOF body command to the camera twist in the optical frame.

    For a roll/pitch-stabilised mount the camera is rigid in the yaw-only body frame,
    at ``position_body_m`` (FRD) with ``R_body_cam(tilt)``: ``J = V_cam_body @ S``
    where ``V_cam_body = twist_transform(T_body_cam^-1)`` (ViSP's ``cVe``) and ``S``
    selects (v_x, v_y, v_z, w_z) (``eJe``).
    """
    T_body_cam = Pose(R_body_cam(tilt_rad), np.asarray(position_body_m, dtype=float))
    return twist_transform(T_body_cam.inverse()) @ SELECT_BODY4


def ibvs_velocity(L: np.ndarray, error: np.ndarray, gain: float) -> np.ndarray:
    """Eq. 11: ``v = -lambda L+ e`` (Moore-Penrose pseudo-inverse, minimum-norm for a wide L)."""
    L = np.atleast_2d(np.asarray(L, dtype=float))
    e = np.asarray(error, dtype=float).ravel()
    if L.shape[0] != e.size:
        raise ValueError(f"ibvs_velocity: L has {L.shape[0]} rows but the error has {e.size} entries")
    return -float(gain) * (np.linalg.pinv(L) @ e)


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: large gain near the goal, small gain far from it.

    ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf`` with ``x = ||e||_inf``;
    ``gain_at_zero = l0``, ``gain_at_infinity = linf``, ``slope_at_zero = l0'``.
    """

    gain_at_zero: float = 1.5
    gain_at_infinity: float = 0.5
    slope_at_zero: float = 10.0

    def __post_init__(self):
        if not (self.gain_at_zero >= self.gain_at_infinity > 0) or self.slope_at_zero < 0:
            raise ValueError(f"AdaptiveGain: need gain_at_zero >= gain_at_infinity > 0 and slope_at_zero >= 0 "
                             f"(got {self.gain_at_zero}, {self.gain_at_infinity}, {self.slope_at_zero})")

    def __call__(self, error) -> float:
        return adaptive_gain(float(np.max(np.abs(error))), self.gain_at_zero, self.gain_at_infinity,
                             self.slope_at_zero)


def adaptive_gain(x: float, gain_at_zero: float, gain_at_infinity: float, slope_at_zero: float) -> float:
    """``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf`` (vpAdaptiveGain::value)."""
    d = gain_at_zero - gain_at_infinity
    if d <= 0:
        return float(gain_at_infinity)
    return float(d * np.exp(-slope_at_zero * x / d) + gain_at_infinity)


@dataclass(frozen=True)
class Limits4:
    """Saturation of a 4-DOF command (forward, right, down, yaw rate): the translational speed, the yaw
    rate and, when given, the horizontal and vertical speeds; the whole vector is scaled by one factor
    so its direction is kept (:func:`saturate`)."""

    max_speed_m_s: float = 1.0
    max_yaw_rate_rad_s: float = 0.5
    max_xy_m_s: float | None = None
    max_z_m_s: float | None = None

    def __post_init__(self):
        limits = [self.max_speed_m_s, self.max_yaw_rate_rad_s] + [v for v in (self.max_xy_m_s, self.max_z_m_s)
                                                                  if v is not None]
        if any(not v > 0 for v in limits):
            raise ValueError(f"Limits4: limits must be > 0 (got {self})")


def saturate(v4: np.ndarray, limits: Limits4) -> np.ndarray:
    """Scale ``(forward, right, down, yaw_rate)`` by one factor so every limit holds: the one saturation
    of every command (the control laws, the mission's speed limits, the safety filter)."""
    v = np.asarray(v4, dtype=float)
    k = 1.0
    for value, limit in ((float(np.linalg.norm(v[:3])), limits.max_speed_m_s), (abs(float(v[3])), limits.max_yaw_rate_rad_s),
                         (float(np.hypot(v[0], v[1])), limits.max_xy_m_s), (abs(float(v[2])), limits.max_z_m_s)):
        if limit is not None and value > limit:
            k = min(k, limit / value)
    return v * k


def servo_command(features, desired, depth_m: float | None, J: np.ndarray, gain,
                  variant: str = "classical", limits: Limits4 | None = None, plane=None) -> VelocityBodyFrd:
    """One Part-IBVS step (eq. 11-13) as a body-frame command.

    ``features`` is a :class:`MomentFeatures` or :class:`NormalisedMomentFeatures`; ``desired``
    the goal vector (``[0, 0, a*]`` or ``[0, 0, Z*]``); ``depth_m`` the depth used in ``L``
    (from the reconstruction, or :func:`control.moments.depth_from_area`; None lets normalised
    features use their own ``a_n``); ``gain`` a number or a callable of the error
    (:class:`AdaptiveGain`); ``limits`` saturates keeping the direction.
    """
    s = features.as_array()
    e = s - np.asarray(desired, dtype=float)
    L4 = features.interaction(depth_m, plane, variant) @ J
    lam = gain(e) if callable(gain) else float(gain)
    v4 = ibvs_velocity(L4, e, lam)
    if limits is not None:
        v4 = saturate(v4, limits)
    return VelocityBodyFrd.from_array(v4)


def part_features(mask: np.ndarray, camera: PinholeCamera, desired_area: float,
                  desired_depth_m: float | None = None, kind: str = DEFAULT_FEATURES):
    """(features, desired) for Part-IBVS of one mask: ``[x_g, y_g, a]`` toward ``[0, 0, a*]``, or the
    normalised ``[x_n, y_n, a_n]`` toward ``[0, 0, Z*]`` (needs ``desired_depth_m``)."""
    m = MomentFeatures.from_mask(mask, camera)
    if kind == "centroid_area":
        return m, np.array([0.0, 0.0, float(desired_area)])
    if kind == "normalised":
        if desired_depth_m is None:
            raise ValueError("part_features: kind='normalised' needs desired_depth_m (Z*), e.g. depth_from_area")
        f = NormalisedMomentFeatures.from_moments(m, desired_area, desired_depth_m)
        return f, f.desired()
    raise ValueError(f"part_features: unknown kind {kind!r} (known: {', '.join(FEATURE_SETS)})")
