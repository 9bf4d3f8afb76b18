"""The safety filter every velocity command passes through before the setpoint streamer (docs/design.md "Safety").

Pure: ``SafetyFilter(cfg).apply(cmd, pose, hull_world_m, dt_s) -> (cmd', reasons)``. In order:

1. speed and yaw-rate limits (one scale factor, so the direction is kept);
2. each keep-out constraint, as a signed margin ``s`` (metres left before the limit; negative
   once past it) and the unit direction ``n`` toward the limit:
   - clearance to the car's hull estimate (``control.hull``): ``s = d_hull - drone_radius_m -
     min_clearance_m`` (clearance of the drone's collision sphere);
   - range ahead, when a forward rangefinder reads one (``range_ahead_m``, from the body's centre):
     ``s = range - drone_radius_m - min_range_clearance_m`` toward the level forward axis. The hull
     estimate is built from the CNN's keypoints and drifting odometry (0.1-0.2 m off at a car's
     front in CNN flights); a measured range is not;
   - geofence: a horizontal radius around the car's estimated centre, or a NED box;
   - altitude band: height above home in ``[min_height_m, max_height_m]``; the floor uses
     ``height_m`` (a rangefinder's, control/range_height.py) when given, else odometry.
   The velocity toward a limit is capped at ``a(s) = min(s / (2 dt), max_speed s / slow_zone_m)``
   (it never covers more than half the gap in one period and ramps down near it); past the
   limit, the component toward it is removed and ``push_out_m_s`` is added away from it.
   Brake: the cap holds the command, not the drone. When the drone's measured velocity toward the
   limit ``u`` exceeds ``a(s) + brake_tolerance_m_s`` (a gust pushes it, the autopilot overshoots),
   the command toward it becomes at most ``a(s) - brake_gain (u - a(s))`` (past the limit, ``a`` is
   0 on top of the push-out): the velocity loop then pushes back in proportion to the excess.
   Ground-truth flights never come within 0.15 m/s of the cap (docs/decisions.md), so the brake acts
   only on a drone moving faster than its commands allowed.
3. the speed limit again.

Every change is reported as a :class:`SafetyReason` (which :class:`Limit` acted, and what was measured
and done), rendered ``"<limit>: <detail>"`` only for the run log.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from config.loader import bounded

from .hull import ConvexHullDistance
from .ibvs import Limits4, saturate
from .servo_task import cap_toward
from .types import PoseNed, VelocityBodyFrd


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety filter (YAML angles in degrees, converted at use)."""

    max_speed_m_s: float = bounded(1.0, lo=0.0, lo_open=True, hi=20.0)
    max_yaw_rate_deg_s: float = bounded(30.0, lo=0.0, lo_open=True, hi=720.0)
    # Minimum clearance from the drone's collision sphere (radius ``drone_radius_m``, centred on
    # the odometry position) to the car's hull estimate; with radius 0, from the drone's centre.
    min_clearance_m: float = bounded(1.0, lo=0.0, hi=20.0)
    drone_radius_m: float = bounded(0.0, lo=0.0, hi=5.0)
    # Minimum clearance from the sphere to the surface a forward rangefinder measures (apply's
    # ``range_ahead_m``): a last line under the hull's, for when the hull estimate is off.
    min_range_clearance_m: float = bounded(0.1, lo=0.0, hi=20.0)
    # Within this distance beyond a limit, the speed toward it ramps down to zero.
    slow_zone_m: float = bounded(1.0, lo=0.0, lo_open=True, hi=50.0)
    push_out_m_s: float = bounded(0.2, lo=0.0, hi=5.0)
    # The brake on a measured approach faster than the cap allows (module docstring); gain 0: off.
    brake_gain: float = bounded(3.0, lo=0.0, hi=20.0)
    brake_tolerance_m_s: float = bounded(0.05, lo=0.0, hi=5.0)
    # Horizontal radius around the car's estimated centre; used when no box is given.
    geofence_radius_m: float = bounded(15.0, lo=0.5, hi=10000.0)
    # (north_min, north_max, east_min, east_max) in the local NED world; overrides the radius.
    geofence_box_ned_m: tuple[float, float, float, float] | None = None
    # Height above home (where the drone rested on the ground; the simulated drone's centre is
    # then 0.3 m up). A 10 % wheel picture is taken with the camera ~0.5 m above the ground.
    min_height_m: float = bounded(0.5, lo=-1000.0, hi=10000.0)
    max_height_m: float = bounded(8.0, lo=-1000.0, hi=10000.0)

    def __post_init__(self):
        if self.max_height_m <= self.min_height_m:
            raise ValueError(f"max_height_m ({self.max_height_m}) must exceed min_height_m ({self.min_height_m})")
        box = self.geofence_box_ned_m
        if box is not None and (len(box) != 4 or box[0] >= box[1] or box[2] >= box[3]):
            raise ValueError(f"geofence_box_ned_m must be (north_min, north_max, east_min, east_max) "
                             f"with min < max, got {box}")


class Limit(str, enum.Enum):
    """What made the filter change a command."""

    SPEED = "speed_limit"
    CLEARANCE = "clearance"
    RANGE_AHEAD = "range_ahead"
    GEOFENCE = "geofence"
    ALTITUDE_MIN = "altitude_min"
    ALTITUDE_MAX = "altitude_max"
    INVALID_COMMAND = "invalid_command"
    NO_POSITION = "no_position"


@dataclass(frozen=True)
class SafetyReason:
    """One change the filter made: the limit that acted and, for the log, what it measured and did."""

    limit: Limit
    detail: str

    def __str__(self) -> str:
        return f"{self.limit.value}: {self.detail}"


@dataclass(frozen=True)
class _Limit:
    name: Limit
    margin_m: float  # metres left before the limit (negative past it)
    toward: np.ndarray  # unit NED direction toward the limit
    value: str  # what was measured, for the reason


class SafetyFilter:
    """Applies a :class:`SafetyConfig` to one command at a time; holds no state."""

    def __init__(self, cfg: SafetyConfig = SafetyConfig()):
        self.cfg = cfg
        self.limits = Limits4(cfg.max_speed_m_s, np.radians(cfg.max_yaw_rate_deg_s))

    def apply(self, cmd: VelocityBodyFrd, pose: PoseNed, hull_world_m=None, dt_s: float = 0.05,
              fence_center_ned_m=None, home_down_m: float = 0.0,
              height_m: float | None = None, range_ahead_m: float | None = None,
              velocity_ned_m_s=None) -> tuple[VelocityBodyFrd, list[SafetyReason]]:
        """The filtered command and the reasons it changed (empty when it passed untouched).

        ``hull_world_m``: the hull estimate as world points (M, 3) or a ready
        :class:`ConvexHullDistance` (None: no estimate yet, clearance unchecked).
        ``fence_center_ned_m``: the geofence centre (default: the hull's centroid; without
        either, only a box fence applies). ``home_down_m``: the home's NED down. ``height_m``:
        height above home measured by a rangefinder (None: the floor uses odometry too). ``range_ahead_m``:
        a forward rangefinder's distance from the body's centre to what is ahead (None or NaN: none).
        ``velocity_ned_m_s``: the drone's measured velocity (odometry) for the brake (None or NaN: no brake).
        """
        if dt_s <= 0:
            raise ValueError(f"SafetyFilter.apply: dt_s must be > 0 (got {dt_s})")
        reasons: list[SafetyReason] = []
        v4 = cmd.as_array()
        if not np.all(np.isfinite(v4)):
            return VelocityBodyFrd.zero(), [SafetyReason(Limit.INVALID_COMMAND, f"{v4.tolist()} is not finite, hover")]
        v4 = self._speed_limits(v4, reasons)
        hull = _as_hull(hull_world_m)
        if fence_center_ned_m is None and hull is not None:
            fence_center_ned_m = hull.centroid_m
        v_ned = pose.as_pose().R @ v4[:3]
        measured = None if velocity_ned_m_s is None else np.asarray(velocity_ned_m_s, dtype=float)
        if measured is not None and not np.all(np.isfinite(measured)):
            measured = None
        for lim in self._constraints(pose, hull, fence_center_ned_m, home_down_m, height_m, range_ahead_m):
            v_ned = self._enforce(lim, v_ned, dt_s, reasons, measured)
        v4 = np.concatenate([pose.as_pose().R.T @ v_ned, v4[3:]])
        v4 = self._speed_limits(v4, reasons, again=True)
        return VelocityBodyFrd.from_array(v4), reasons

    def _speed_limits(self, v4: np.ndarray, reasons: list[SafetyReason], again: bool = False) -> np.ndarray:
        out = saturate(v4, self.limits)
        if not np.allclose(out, v4):
            speed, yaw = np.linalg.norm(v4[:3]), abs(v4[3])
            reasons.append(SafetyReason(Limit.SPEED, f"{speed:.2f} m/s, {np.degrees(yaw):.1f} deg/s scaled to "
                                        f"<= {self.cfg.max_speed_m_s:.2f} m/s, {self.cfg.max_yaw_rate_deg_s:.1f} deg/s"
                                        + (" (after push-out)" if again else "")))
        return out

    def _constraints(self, pose: PoseNed, hull, center, home_down_m, height_m=None, range_ahead_m=None) -> list[_Limit]:
        cfg, p = self.cfg, pose.position_m
        out = []
        if hull is not None:
            d, n_out = hull.query(p)
            d = d - cfg.drone_radius_m  # from the collision sphere
            out.append(_Limit(Limit.CLEARANCE, d - cfg.min_clearance_m, -n_out,
                              f"{d:.2f} m to the hull (min {cfg.min_clearance_m:.2f} m)"))
        if range_ahead_m is not None and np.isfinite(range_ahead_m):
            d = float(range_ahead_m) - cfg.drone_radius_m
            forward = np.array([np.cos(pose.yaw_rad), np.sin(pose.yaw_rad), 0.0])
            out.append(_Limit(Limit.RANGE_AHEAD, d - cfg.min_range_clearance_m, forward,
                              f"{d:.2f} m ahead (rangefinder; min {cfg.min_range_clearance_m:.2f} m)"))
        if cfg.geofence_box_ned_m is not None:
            n0, n1, e0, e1 = cfg.geofence_box_ned_m
            for margin, axis, sign, what in ((p[0] - n0, 0, -1.0, "north_min"), (n1 - p[0], 0, 1.0, "north_max"),
                                             (p[1] - e0, 1, -1.0, "east_min"), (e1 - p[1], 1, 1.0, "east_max")):
                toward = np.zeros(3)
                toward[axis] = sign
                out.append(_Limit(Limit.GEOFENCE, margin, toward, f"{what} margin {margin:.2f} m"))
        elif center is not None:
            r = np.array([p[0] - center[0], p[1] - center[1], 0.0])
            dist = float(np.linalg.norm(r))
            toward = r / dist if dist > 1e-9 else np.array([1.0, 0.0, 0.0])
            out.append(_Limit(Limit.GEOFENCE, cfg.geofence_radius_m - dist, toward,
                              f"{dist:.2f} m from the centre (radius {cfg.geofence_radius_m:.2f} m)"))
        h = home_down_m - p[2]  # height above home
        ranged = height_m is not None and np.isfinite(height_m)
        h_floor = float(height_m) if ranged else h
        out.append(_Limit(Limit.ALTITUDE_MIN, h_floor - cfg.min_height_m, np.array([0.0, 0.0, 1.0]),
                          f"height {h_floor:.2f} m{' (rangefinder)' if ranged else ''} (min {cfg.min_height_m:.2f} m)"))
        out.append(_Limit(Limit.ALTITUDE_MAX, cfg.max_height_m - h, np.array([0.0, 0.0, -1.0]),
                          f"height {h:.2f} m (max {cfg.max_height_m:.2f} m)"))
        return out

    def _enforce(self, lim: _Limit, v_ned: np.ndarray, dt_s: float, reasons: list[SafetyReason],
                 measured: np.ndarray | None = None) -> np.ndarray:
        cfg = self.cfg
        v_toward = float(v_ned @ lim.toward)
        allowed = 0.0 if lim.margin_m < 0 else min(lim.margin_m / (2 * dt_s),
                                                   cfg.max_speed_m_s * lim.margin_m / cfg.slow_zone_m)
        brake, excess = 0.0, 0.0
        if measured is not None and cfg.brake_gain > 0:
            excess = float(measured @ lim.toward) - allowed
            if excess > cfg.brake_tolerance_m_s:
                brake = cfg.brake_gain * excess
        braked = f"; moving toward it at {allowed + excess:.2f} m/s, braking by {brake:.2f} m/s" if brake else ""
        if lim.margin_m < 0:
            v_new = v_ned - max(v_toward, 0.0) * lim.toward - (cfg.push_out_m_s + brake) * lim.toward
            reasons.append(SafetyReason(lim.name, f"{lim.value}, past the limit by {-lim.margin_m:.2f} m: "
                                        f"approach removed, pushing out at {cfg.push_out_m_s:.2f} m/s{braked}"))
            return v_new
        cap = allowed - brake
        if v_toward <= cap:
            return v_ned
        reasons.append(SafetyReason(lim.name, f"{lim.value}: speed toward it {v_toward:.2f} m/s capped at "
                                    f"{cap:.2f} m/s{braked}"))
        return cap_toward(v_ned, lim.toward, cap)


def _as_hull(hull_world_m) -> ConvexHullDistance | None:
    if hull_world_m is None or isinstance(hull_world_m, ConvexHullDistance):
        return hull_world_m
    return ConvexHullDistance(hull_world_m)
