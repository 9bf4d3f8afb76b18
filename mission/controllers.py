"""The control functions the mission calls, bundled so the mission can be tested with doubles.

The mission decides *when* (states, convergence, timeouts); these functions
decide *how* (geometry and control laws of ``control/``). The runner binds the
real ones (gains, limits, the template, the camera mount) with
``functools.partial``; tests pass simple doubles. Nothing here imports
``control/`` modules other than geometry and types, so the mission builds and
is tested before the control laws land.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from control.geometry import PinholeCamera, Pose, rot_z, wrap_angle
from control.ibvs import Limits4
from control.ibvs import saturate as ibvs_saturate
from control.types import PoseNed, VelocityBodyFrd

from .plan import MaskTarget, SpeedConfig


class TriangulationLike(Protocol):
    """What ``control.triangulation.triangulate`` returns."""

    points_world: np.ndarray  # (N, 3)
    ok: np.ndarray  # (N,) bool
    reprojection_px: np.ndarray  # (N,)


class InductionLike(Protocol):
    """What ``control.pose_induction.induce_vantage_poses`` returns (the fields the mission reads)."""

    T_world_template: Pose  # car/template frame in the world (FRD-like, origin on the ground)
    scale: float
    vantage_T_world_cam: dict[str, Pose]  # desired camera pose per side (eq. 2)
    residual_m: float
    hull_world_m: np.ndarray  # (M, 3) hull estimate for the safety filter


# (camera, T_world_cam_a, T_world_cam_b, uv_a (N,2), uv_b (N,2)) -> TriangulationLike
TriangulateFn = Callable[[PinholeCamera, Pose, Pose, np.ndarray, np.ndarray], Any]
# (points_world {keypoint: (3,)}, method=..., rng=...) -> InductionLike; ValueError or None: failure
InduceFn = Callable[[dict[str, np.ndarray], np.random.Generator], Any]
# (T_world_cam now, T_world_cam desired) -> body command (eq. 3-4 through the 4-DOF map)
PbvsFn = Callable[[Pose, Pose], VelocityBodyFrd]
# (mask (H,W) bool, desired moments, depth_m) -> body command (eq. 11-13)
ImageServoFn = Callable[[np.ndarray, MaskTarget, float], VelocityBodyFrd]
# (induction, from side, to side, T_world_cam at from, T_world_cam at to, margin_m) -> waypoints
CornerFn = Callable[[Any, str, str, Pose, Pose, float], list[Pose]]


def optical_heading_rad(T_world_cam: Pose) -> float:
    """Heading (NED yaw) of the camera's optical axis."""
    z = T_world_cam.R[:, 2]
    return float(np.arctan2(z[1], z[0]))


def ellipse_corner_waypoints(induction: Any, side_from: str, side_to: str, T_from: Pose,
                             T_to: Pose, margin_m: float) -> list[Pose]:
    """One corner waypoint between two adjacent vantages, on an ellipse around the car (sec. 6).

    The ellipse is centred on the car, aligned with its axes, with semi-axes the
    hull's half-extents plus ``margin_m``; the waypoint lies at the bearing
    halfway (shorter arc) between the two vantages, at their mean height, its
    camera turned toward the car centre with the target vantage's tilt.
    """
    T_wc = induction.T_world_template
    hull_car = T_wc.inverse().apply(np.asarray(induction.hull_world_m, dtype=float))
    centre = hull_car.mean(axis=0) if len(hull_car) else np.zeros(3)
    a = float(np.max(np.abs(hull_car[:, 0] - centre[0]))) + margin_m if len(hull_car) else margin_m
    b = float(np.max(np.abs(hull_car[:, 1] - centre[1]))) + margin_m if len(hull_car) else margin_m
    bearings = []
    for T in (T_from, T_to):
        p = T_wc.inverse().apply(T.t) - centre
        bearings.append(np.arctan2(p[1], p[0]))
    phi = bearings[0] + 0.5 * float(wrap_angle(bearings[1] - bearings[0]))
    r = a * b / np.hypot(b * np.cos(phi), a * np.sin(phi))
    p_car = centre + np.array([r * np.cos(phi), r * np.sin(phi), 0.0])
    p_world = T_wc.apply(p_car)
    p_world[2] = 0.5 * (T_from.t[2] + T_to.t[2])
    look = T_wc.apply(centre) - p_world
    turn = np.arctan2(look[1], look[0]) - optical_heading_rad(T_to)
    return [Pose(rot_z(turn) @ T_to.R, p_world)]


def saturate(cmd: VelocityBodyFrd, speeds: SpeedConfig) -> VelocityBodyFrd:
    """The mission's speed limits (horizontal, vertical, yaw rate) on a command, its direction kept
    (control/ibvs.py ``saturate``, the one saturation every command passes)."""
    limits = Limits4(math.inf, math.radians(speeds.max_yaw_rate_deg_s), speeds.max_xy_m_s, speeds.max_z_m_s)
    return VelocityBodyFrd.from_array(ibvs_saturate(cmd.as_array(), limits))


@dataclass(frozen=True)
class Controllers:
    """The functions the mission needs. Bind parameters with ``functools.partial``.

    ``camera_pose``: odometry -> T_world_cam (``control.geometry.T_world_cam``
    with the configured tilt, mount and offset). ``triangulate``:
    ``control.triangulation.triangulate``. ``induce``: points -> induction, e.g.
    ``partial(induce_vantage_poses, template=..., camera=..., method=...)`` with
    ``rng`` passed by keyword. ``pbvs``: ``partial(pbvs_velocity, gains=...,
    limits=..., J=...)``. ``image_servo``: moments of the mask -> ``servo_command``.
    ``corner_waypoints``: the ellipse helper (default here). ``keypoint_world``: a part's
    keypoint on the placed template (the depth of Part-IBVS when it was not triangulated).
    mission/wiring.py binds all of them from ``control/``.
    """

    camera_pose: Callable[[PoseNed], Pose]
    triangulate: TriangulateFn
    induce: InduceFn
    pbvs: PbvsFn
    image_servo: ImageServoFn
    corner_waypoints: CornerFn = ellipse_corner_waypoints
    # (induction, keypoint name) -> the keypoint of the placed template in the world, or None
    keypoint_world: Callable[[Any, str], np.ndarray | None] = lambda induction, name: None
    # (camera, [T_world_cam] * V, uv (V, 2)) -> one point from all its sightings
    # (``control.triangulation.triangulate_views``); None: keypoints keep their first triangulation
    triangulate_views: Callable[[PinholeCamera, list, np.ndarray], Any] | None = None



# A face of the hull (config/categories/*.yaml ``faces``) as (axis, sign) in the template frame
# (x forward, y right). A uniformly scaled template misplaces the faces of an object whose
# proportions differ from the template's (measured on the 12 evaluation cars with exact keypoints:
# faces off by up to 0.4 m, and by 1 m for a van's rear); each half-axis of the placed hull whose
# face keypoints were reconstructed is stretched so that the face keeps the template's offset from them.
FACE_AXES = {"front": (0, +1.0), "back": (0, -1.0), "left": (1, -1.0), "right": (1, +1.0)}


def face_corrected_hull_world(induction: Any, points_world: dict[str, np.ndarray],
                              keypoint_world: Callable[[Any, str], np.ndarray | None],
                              faces: dict[str, tuple[str, ...]], limits: tuple[float, float]) -> np.ndarray:
    """The induced hull with each face (front, back, left, right) moved to its keypoints ``faces[face]``.

    In the induced car frame (x forward, y right), for a face with reconstructed keypoints K,
    the face's new position is ``f' = f + mean_K(q_k - p_k)`` along its axis (``q`` the
    reconstructed keypoint, ``p`` the placed template's); the hull points on that side of the
    centre are stretched by ``f' / f``, bounded by ``limits`` (``induction.face_stretch``).
    """
    hull = np.asarray(induction.hull_world_m, dtype=float)
    T_inv = induction.T_world_template.inverse()
    h = T_inv.apply(hull)
    centre = 0.5 * (h.min(axis=0) + h.max(axis=0))
    out = h.copy()
    for face, names in faces.items():
        axis, sign = FACE_AXES[face]
        shifts = []
        for name in names:
            p, q = keypoint_world(induction, name), points_world.get(name)
            if p is not None and q is not None:
                shifts.append(float(T_inv.apply(np.asarray(q, float))[axis] - T_inv.apply(np.asarray(p, float))[axis]))
        if not shifts:
            continue
        rel = h[:, axis] - centre[axis]
        face = float(np.max(sign * rel))
        if face <= 1e-6:
            continue
        # Both ways: outward only left scale errors of the fit (x1.2 measured) blocking every
        # part of a side. A keypoint triangulated along the face's normal errs most along it, so
        # the part approach does not rely on this hull alone (control.servo_task.ApproachCap).
        ratio = float(np.clip((face + sign * np.mean(shifts)) / face, *limits))
        side = sign * rel > 0
        out[side, axis] = centre[axis] + rel[side] * ratio
    return induction.T_world_template.apply(out)
