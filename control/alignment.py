"""Alignment of a partial semantic reconstruction with the template (sec. 5.4, eq. 2).

Two ways to relate the template frame Y to the reconstruction's frame X:

- the paper's rule-based **axis protocol**: one keypoint gives the origin of a
  canonical frame v, keypoint pairs give its axes (paper: origin at the right
  front wheel, x toward the left front wheel, y toward the right rear wheel);
  the same rule applied to X and to Y gives ``vT_X`` and ``vT_Y``, and the
  scale is the ratio of the longest visible side (keypoint pair);
- a **gravity-constrained similarity** fit: both frames have z down (NED and
  the FRD-like car frame), so ``dst ~ s rot_z(yaw) src + t`` has 5 unknowns,
  solved in closed form (Umeyama's least squares, restricted to a rotation
  about z), inside RANSAC over 2-point samples.

Eq. 2: ``F*_X = (vT_X)^-1 vT_Y F*_Y``; :func:`induce_pose` implements it, with
the template's canonical coordinates scaled by ``s`` when the sizes differ.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .geometry import Pose, rot_z

RANSAC_THRESHOLD_M = 0.3  # a keypoint farther than this from the fitted template point is an outlier
RANSAC_ITERATIONS = 100
SCALE_RANGE = (0.6, 1.6)  # plausible size ratios of a car to the template (RANSAC hypotheses outside fail)
MIN_HORIZONTAL_M = 0.2  # an axis rule's keypoints must be this far apart horizontally
DOWN = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Similarity:
    """``dst = scale * rot_z(yaw_rad) @ src + t``; ``inliers`` (N,) of the fit."""

    scale: float
    yaw_rad: float
    t: np.ndarray
    inliers: np.ndarray
    residual_m: float  # RMS distance over the inliers

    @property
    def R(self) -> np.ndarray:
        return rot_z(self.yaw_rad)

    def apply(self, points) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=float) @ self.R.T + self.t

    def as_pose_and_scale(self) -> tuple[Pose, float]:
        """The rigid part ``T_dst_src`` (applied after scaling by ``scale``) and the scale."""
        return Pose(self.R, self.t), self.scale


def fit_similarity_yaw(src, dst, weights=None, ransac: bool = True, rng: np.random.Generator | None = None,
                       threshold_m: float = RANSAC_THRESHOLD_M, iterations: int = RANSAC_ITERATIONS,
                       scale_range: tuple[float, float] = SCALE_RANGE) -> Similarity:
    """Fit ``dst ~ s rot_z(yaw) src + t`` to corresponding points (N, 3), N >= 2.

    With ``ransac`` (and N >= 3) 2-point samples propose hypotheses (``rng``
    draws them; all pairs are tried when there are few), the one with the most
    inliers (ties: smaller residual) is refitted on its inliers. Hypotheses
    with a scale outside ``scale_range`` are discarded.
    """
    src, dst = (np.asarray(a, dtype=float).reshape(-1, 3) for a in (src, dst))
    n = len(src)
    if n != len(dst) or n < 2:
        raise ValueError(f"fit_similarity_yaw: need >= 2 matching points, got {len(src)} and {len(dst)}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(n)
    if np.any(w < 0) or not np.all(np.isfinite(src)) or not np.all(np.isfinite(dst)):
        raise ValueError("fit_similarity_yaw: points must be finite and weights >= 0")
    if not ransac or n < 3:
        s, yaw, t = _closed_form(src, dst, w)
        return _finish(src, dst, s, yaw, t, np.ones(n, bool))
    best, best_key = None, (-1, np.inf)
    for i, j in _pairs(n, iterations, rng):
        sub = np.array([i, j])
        s, yaw, t = _closed_form(src[sub], dst[sub], w[sub])
        if not scale_range[0] <= s <= scale_range[1]:
            continue
        err = np.linalg.norm(s * src @ rot_z(yaw).T + t - dst, axis=1)
        inl = err <= threshold_m
        if inl.sum() < 2:
            continue
        key = (int(inl.sum()), float(np.sqrt(np.mean(err[inl] ** 2))))
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
            best, best_key = inl, key
    if best is None or best.sum() < 2:
        raise ValueError("fit_similarity_yaw: no hypothesis within scale_range explains two points")
    for _ in range(2):  # refit on the inliers, re-select once
        s, yaw, t = _closed_form(src[best], dst[best], w[best])
        err = np.linalg.norm(s * src @ rot_z(yaw).T + t - dst, axis=1)
        new = err <= threshold_m
        if new.sum() < 2:
            break
        best = new
    s, yaw, t = _closed_form(src[best], dst[best], w[best])
    return _finish(src, dst, s, yaw, t, best)


def _closed_form(src, dst, w) -> tuple[float, float, np.ndarray]:
    """Weighted least squares of ``s rot_z(yaw) src + t - dst`` (Umeyama 1991, yaw-only rotation)."""
    wn = w / w.sum()
    mu_s, mu_d = wn @ src, wn @ dst
    a, b = src - mu_s, dst - mu_d
    # sum w (a . R b') is maximised by yaw = atan2(sum w (a x b)_z, sum w (a_xy . b_xy))
    cross = wn @ (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    dot_xy = wn @ (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    yaw = float(np.arctan2(cross, dot_xy))
    R = rot_z(yaw)
    var = wn @ np.einsum("ij,ij->i", a, a)
    s = float(wn @ np.einsum("ij,ij->i", b, a @ R.T) / var) if var > 1e-12 else 1.0
    return s, yaw, mu_d - s * R @ mu_s


def _finish(src, dst, s, yaw, t, inliers) -> Similarity:
    err = np.linalg.norm(s * src @ rot_z(yaw).T + t - dst, axis=1)
    return Similarity(s, yaw, t, inliers, float(np.sqrt(np.mean(err[inliers] ** 2))))


def _pairs(n: int, iterations: int, rng):
    all_pairs = list(itertools.combinations(range(n), 2))
    if len(all_pairs) <= iterations:
        return all_pairs
    rng = np.random.default_rng(0) if rng is None else rng
    return [tuple(rng.choice(n, 2, replace=False)) for _ in range(iterations)]


# --- the axis protocol -----------------------------------------------------------------------


@dataclass(frozen=True)
class AxisRule:
    """One way to place the canonical frame: its origin keypoint and keypoint pairs along its axes.

    ``x_pair = (a, b)`` means the canonical x axis points from keypoint a to b
    (likewise ``y_pair``). The canonical frame of the default protocol is the
    paper's: x from the car's right to its left, y from its front to its rear,
    z up (x cross y). With gravity known one pair is enough.
    """

    origin: str
    x_pair: tuple[str, str] | None = None
    y_pair: tuple[str, str] | None = None

    @property
    def names(self) -> set[str]:
        return {self.origin, *(self.x_pair or ()), *(self.y_pair or ())}


# Tried in order; the first whose keypoints are all present is used.
DEFAULT_PROTOCOL: tuple[AxisRule, ...] = (
    AxisRule("wheel_rf", ("wheel_rf", "wheel_lf"), ("wheel_rf", "wheel_rb")),  # the paper's
    AxisRule("wheel_rb", ("wheel_rb", "wheel_lb"), ("wheel_rf", "wheel_rb")),
    AxisRule("wheel_lf", ("wheel_rf", "wheel_lf"), ("wheel_lf", "wheel_lb")),
    AxisRule("wheel_rf", None, ("wheel_rf", "wheel_rb")),  # right side
    AxisRule("wheel_lf", None, ("wheel_lf", "wheel_lb")),  # left side
    AxisRule("headlight_r", ("headlight_r", "headlight_l")),  # front
    AxisRule("taillight_r", ("taillight_r", "taillight_l")),  # back
    AxisRule("windshield_ur", ("windshield_ur", "windshield_ul")),
    AxisRule("rearwindow_ur", ("rearwindow_ur", "rearwindow_ul")),
    AxisRule("mirror_r", ("mirror_r", "mirror_l")),
)


def select_rule(points: dict, protocol=DEFAULT_PROTOCOL) -> AxisRule | None:
    """The first rule of ``protocol`` whose keypoints are all in ``points``."""
    return next((r for r in protocol if r.names <= set(points)), None)


def axis_protocol_frame(points: dict[str, np.ndarray], protocol=DEFAULT_PROTOCOL,
                        gravity: bool = True) -> Pose | None:
    """The canonical frame placed by the first usable rule: ``T_frame_v`` (None if no rule fits).

    The result is the inverse of eq. 2's ``vT_X`` (``vT_X = axis_protocol_frame(points_X).inverse()``).

    ``points`` are keypoints in a frame with z down (world NED or the car
    frame). With ``gravity`` the canonical z is up and the yaw comes from the
    rule's pairs (the circular mean when it has both); without it, the paper's
    construction: x along its pair, y along its pair made orthogonal to x
    (Gram-Schmidt), z = x cross y (needs both pairs).
    """
    rule = select_rule(points, [r for r in protocol if gravity or (r.x_pair and r.y_pair)])
    if rule is None:
        return None
    p = {k: np.asarray(v, dtype=float) for k, v in points.items()}
    if not gravity:
        x = _unit(p[rule.x_pair[1]] - p[rule.x_pair[0]])
        y = p[rule.y_pair[1]] - p[rule.y_pair[0]]
        y = _unit(y - (y @ x) * x)
        return Pose(np.column_stack([x, y, np.cross(x, y)]), p[rule.origin])
    angles = []  # the heading of canonical x, in the points' frame, from each pair
    for pair, offset in ((rule.x_pair, 0.0), (rule.y_pair, np.pi / 2)):
        if pair is None:
            continue
        d = p[pair[1]] - p[pair[0]]
        if np.hypot(d[0], d[1]) < MIN_HORIZONTAL_M:
            return None
        # canonical y = z_up cross x; with z down in the points' frame, y's heading is x's - pi/2
        angles.append(np.arctan2(d[1], d[0]) + offset)
    heading = float(np.arctan2(np.mean(np.sin(angles)), np.mean(np.cos(angles))))
    x = np.array([np.cos(heading), np.sin(heading), 0.0])
    z = -DOWN
    return Pose(np.column_stack([x, np.cross(z, x), z]), p[rule.origin])


def longest_side_scale(points_x: dict, points_y: dict) -> float:
    """Size of X relative to Y from the longest keypoint pair visible in X (sec. 5.4)."""
    common = sorted(set(points_x) & set(points_y))
    if len(common) < 2:
        raise ValueError("longest_side_scale: need two keypoints seen in both")
    a, b = max(itertools.combinations(common, 2),
               key=lambda ab: np.linalg.norm(np.subtract(points_x[ab[0]], points_x[ab[1]])))
    dy = np.linalg.norm(np.subtract(points_y[a], points_y[b]))
    return float(np.linalg.norm(np.subtract(points_x[a], points_x[b])) / dy)


def induce_pose(T_v_X: Pose, T_v_Y: Pose, F_Y: Pose, scale: float = 1.0) -> Pose:
    """eq. 2: ``F_X = (vT_X)^-1 vT_Y F_Y``, with the canonical translation of ``F_Y`` times ``scale``.

    ``F_Y`` is a pose in the template frame Y (e.g. ``T_Y_cam``); the result is
    the same pose in X. ``scale`` (size of X over Y) stretches the template
    about the canonical origin.
    """
    F_v = T_v_Y @ F_Y
    return T_v_X.inverse() @ Pose(F_v.R, scale * F_v.t)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError("axis protocol: two keypoints of a rule coincide")
    return v / n


# --- refinement on the images ------------------------------------------------------------------


def refine_similarity_on_views(sim: Similarity, src, dst, views, camera, huber_px: float = 2.0) -> Similarity:
    """Refine ``sim`` (``src`` template points -> ``dst`` world points) on the stereo views' pixels.

    ``views`` is a sequence of ``(T_world_cam, uv)`` with ``uv`` (N, 2) the
    observed pixels of the ``src`` points (NaN where not seen); only the
    inliers of ``sim`` take part. Triangulated
    points err mostly along the viewing rays (depth), by ``z^2 / (f b)`` per
    pixel; fitting the 5 similarity parameters to the pixels of both views
    weighs each observation by its true (pixel) noise instead, the maximum
    likelihood estimate given the template's shape. Huber loss (``huber_px``)
    bounds the pull of the outliers of the 3D fit. Undistorted pinhole ``camera``.
    """
    from scipy.optimize import least_squares

    src, dst = (np.asarray(a, dtype=float).reshape(-1, 3) for a in (src, dst))
    obs = []
    for T, uv in views:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2).copy()
        uv[~sim.inliers] = np.nan
        obs.append((T.inverse(), uv))

    def residuals(x):
        s, R = np.exp(x[0]), rot_z(x[1])
        p_world = s * src @ R.T + x[2:]
        out = []
        for T_cam_world, uv in obs:
            seen = np.isfinite(uv).all(axis=1)
            p = T_cam_world.apply(p_world[seen])
            z = np.maximum(p[:, 2], 1e-3)
            proj = np.column_stack([camera.fx * p[:, 0] / z + camera.cx, camera.fy * p[:, 1] / z + camera.cy])
            out.append((proj - uv[seen]).ravel())
        return np.concatenate(out)

    x0 = np.concatenate([[np.log(sim.scale), sim.yaw_rad], sim.t])
    if residuals(x0).size < 6:
        return sim
    res = least_squares(residuals, x0, loss="huber", f_scale=huber_px, method="trf")
    s, yaw, t = float(np.exp(res.x[0])), float(res.x[1]), res.x[2:]
    if not SCALE_RANGE[0] <= s <= SCALE_RANGE[1]:
        return sim
    return _finish(src, dst, s, yaw, t, sim.inliers)
