"""Two-view triangulation of keypoints: the multiview stereo initialisation (sec. 5.3).

The drone moves sideways between views a and b; the camera poses come from
odometry (``T_world_cam`` of each view), so the reconstruction is metric and in
the odometry (world NED) frame. Each point is solved linearly (DLT on
normalised image coordinates, Hartley & Zisserman, Multiple View Geometry,
sec. 12.2), then refined by Gauss-Newton on the reprojection error of both
views (the "gold standard" cost, H&Z sec. 12.3, here per point with fixed
cameras). A point is rejected (``ok`` False) when its pixels are not finite,
it lies behind (or too near) either camera, the two rays meet at too small an
angle (parallax: a short baseline makes depth meaningless) or it reprojects
worse than ``max_reprojection_px`` in either view.

:func:`triangulate_views` solves one point from any number of views (the same
DLT with two rows per view, H&Z sec. 12.2, then Gauss-Newton over all views):
the re-estimation in flight, where a keypoint is seen from many places and the
widest-parallax views fix the depth that a short first baseline got wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from .geometry import PinholeCamera, Pose

MAX_REPROJECTION_PX = 4.0
MIN_PARALLAX_DEG = 1.0
MIN_DEPTH_M = 0.1
GAUSS_NEWTON_ITERATIONS = 5


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated points in the world frame; rows where ``ok`` is False hold NaN."""

    points_world: np.ndarray  # (N, 3) metres, world (odometry) frame
    ok: np.ndarray  # (N,) bool
    reprojection_px: np.ndarray  # (N,) worse of the two views' reprojection errors (NaN if unsolved)
    parallax_deg: np.ndarray  # (N,) angle between the two rays at the point

    def as_dict(self, names) -> dict[str, np.ndarray]:
        """``{name: point}`` of the accepted points, for :func:`control.pose_induction.induce_vantage_poses`."""
        names = list(names)
        if len(names) != len(self.ok):
            raise ValueError(f"Triangulation.as_dict: {len(names)} names for {len(self.ok)} points")
        return {n: self.points_world[i] for i, n in enumerate(names) if self.ok[i]}


@dataclass(frozen=True, eq=False)
class ViewsTriangulation:
    """One point from V views; ``point_world`` is NaN when not ``ok``."""

    point_world: np.ndarray  # (3,) metres, world (odometry) frame
    ok: bool
    used: np.ndarray  # (V,) bool: views kept (finite, in front, reprojecting within the limit)
    reprojection_px: np.ndarray  # (V,) per-view reprojection error of the final point
    parallax_deg: float  # widest angle between two used rays at the point
    n_views: int  # number of used views


def normalised_points(camera: PinholeCamera, uv) -> np.ndarray:
    """Pixels (N, 2) to undistorted normalised image coordinates (N, 2) (NaN stays NaN)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    if not np.any(camera.distortion):
        return camera.normalise(uv)
    out = np.full(uv.shape, np.nan)
    good = np.isfinite(uv).all(axis=1)
    if good.any():
        und = cv2.undistortPoints(uv[good].reshape(-1, 1, 2), camera.K, camera.distortion)
        out[good] = und.reshape(-1, 2)
    return out


def triangulate(camera: PinholeCamera, T_world_cam_a: Pose, T_world_cam_b: Pose, uv_a, uv_b,
                max_reprojection_px: float = MAX_REPROJECTION_PX,
                min_parallax_deg: float = MIN_PARALLAX_DEG, min_depth_m: float = MIN_DEPTH_M,
                refine: bool = True) -> Triangulation:
    """Triangulate N correspondences ``uv_a``/``uv_b`` (pixels, (N, 2); NaN = not seen).

    Linear DLT then (``refine``) Gauss-Newton on both views' reprojection
    error; see the module docstring for the rejection rules.
    """
    uv_a, uv_b = (np.atleast_2d(np.asarray(u, dtype=float)) for u in (uv_a, uv_b))
    if uv_a.shape != uv_b.shape or uv_a.shape[-1] != 2:
        raise ValueError(f"triangulate: uv_a {uv_a.shape} and uv_b {uv_b.shape} must both be (N, 2)")
    xa, xb = normalised_points(camera, uv_a), normalised_points(camera, uv_b)
    finite = np.isfinite(xa).all(axis=1) & np.isfinite(xb).all(axis=1)
    T_ca, T_cb = T_world_cam_a.inverse(), T_world_cam_b.inverse()
    X = np.full((len(xa), 3), np.nan)
    if finite.any():
        X[finite] = _dlt(T_ca, T_cb, xa[finite], xb[finite])
        if refine:
            X[finite] = _gauss_newton(T_ca, T_cb, xa[finite], xb[finite], X[finite])
    reproj = np.maximum(_reprojection_px(camera, T_ca, X, uv_a), _reprojection_px(camera, T_cb, X, uv_b))
    parallax = _parallax_deg(T_world_cam_a.t, T_world_cam_b.t, X)
    depth_ok = (T_ca.apply(X)[:, 2] > min_depth_m) & (T_cb.apply(X)[:, 2] > min_depth_m)
    with np.errstate(invalid="ignore"):
        ok = finite & depth_ok & (parallax >= min_parallax_deg) & (reproj <= max_reprojection_px)
    X[~ok] = np.nan
    return Triangulation(X, ok, reproj, parallax)


def triangulate_views(camera: PinholeCamera, T_world_cams: Sequence[Pose], uv,
                      max_reprojection_px: float = MAX_REPROJECTION_PX,
                      min_parallax_deg: float = MIN_PARALLAX_DEG,
                      min_depth_m: float = MIN_DEPTH_M) -> ViewsTriangulation:
    """Triangulate one point seen in V >= 2 views (``uv`` (V, 2) pixels, NaN = not seen).

    Linear DLT over all finite views, Gauss-Newton on the summed squared
    reprojection error (H&Z sec. 12.2-12.3); while a view reprojects worse than
    ``max_reprojection_px`` (or has the point behind it), the worst one is
    dropped and the point solved again on the rest. ``ok`` needs two used views,
    a positive depth in each and the widest ray angle >= ``min_parallax_deg``.
    """
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    if uv.shape != (len(T_world_cams), 2):
        raise ValueError(f"triangulate_views: uv {uv.shape} must be ({len(T_world_cams)}, 2), one row per view")
    x = normalised_points(camera, uv)
    T_cw = [T.inverse() for T in T_world_cams]
    R = np.array([T.R for T in T_cw]).reshape(-1, 3, 3)  # once: the drop loop below re-solves up to V - 2 times
    t = np.array([T.t for T in T_cw]).reshape(-1, 3)
    used = np.isfinite(x).all(axis=1)
    X = np.full(3, np.nan)
    while used.sum() >= 2:
        X = _solve_views(R[used], t[used], x[used])
        reproj, depth = _view_errors(camera, R, t, T_cw, X, uv)
        bad = np.where(used, np.where(depth > min_depth_m, np.nan_to_num(reproj, nan=np.inf), np.inf), -1.0)
        if bad.max() <= max_reprojection_px:
            break
        used[int(np.argmax(bad))] = False  # the worst view out, solve again
    reproj, depth = _view_errors(camera, R, t, T_cw, X, uv)
    centres = np.array([T.t for T in T_world_cams]).reshape(-1, 3)[used]
    parallax = _widest_angle_deg(centres, X) if used.sum() >= 2 else 0.0
    ok = bool(used.sum() >= 2 and np.isfinite(X).all() and parallax >= min_parallax_deg)
    return ViewsTriangulation(X if ok else np.full(3, np.nan), ok, used, reproj, parallax,
                              int(used.sum()))


def _solve_views(R: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """DLT with two rows per view, then Gauss-Newton on the normalised reprojection error; ``R`` (V, 3, 3),
    ``t`` (V, 3): the views' world-to-camera rotations and translations. Each step solves the 3x3 normal
    equations (``lstsq`` only when they are singular: in a profiled oracle flight ``lstsq`` took 12 s of the
    62 s spent in mission steps)."""
    P = np.concatenate([R, t[:, :, None]], axis=2)  # (V, 3, 4)
    A = np.concatenate([x[:, :1] * P[:, 2] - P[:, 0], x[:, 1:] * P[:, 2] - P[:, 1]])  # (2V, 4)
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    h = np.linalg.svd(A, full_matrices=False)[2][-1]
    if abs(h[3]) < 1e-12:
        return np.full(3, np.nan)
    X = h[:3] / h[3]
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        p = np.einsum("vij,j->vi", R, X) + t
        z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
        r = (p[:, :2] / z[:, None] - x).ravel()
        d = np.zeros((len(p), 2, 3))
        d[:, 0, 0] = d[:, 1, 1] = 1 / z
        d[:, :, 2] = -p[:, :2] / z[:, None] ** 2
        J = (d @ R).reshape(-1, 3)
        step = _gauss_newton_step(J, r)
        if not np.isfinite(step).all():
            break
        X = X - step
    return X


def _gauss_newton_step(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The least-squares ``step`` of ``J step = r`` ((2V, 3) J): the normal equations when well conditioned."""
    JtJ = J.T @ J
    scale = np.trace(JtJ) / 3.0
    with np.errstate(all="ignore"):
        if np.isfinite(scale) and scale > 0 and np.linalg.det(JtJ) > 1e-12 * scale ** 3:
            return np.linalg.solve(JtJ, J.T @ r)
    return np.linalg.lstsq(J, r, rcond=None)[0]


def _view_errors(camera: PinholeCamera, R: np.ndarray, t: np.ndarray, T_cw: list[Pose], X: np.ndarray,
                 uv: np.ndarray):
    """Per-view reprojection error (px) and depth (m) of one point."""
    p = np.einsum("vij,j->vi", R, X) + t  # (V, 3) in each camera
    if np.any(camera.distortion):
        reproj = np.array([_reprojection_px(camera, T, X[None], uv[i:i + 1])[0] for i, T in enumerate(T_cw)])
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            proj, _ = camera.project(p)
        reproj = np.linalg.norm(proj - uv, axis=1)
    return reproj, p[:, 2]


def _widest_angle_deg(centres: np.ndarray, X: np.ndarray) -> float:
    """The largest angle between two rays from the camera centres to the point."""
    rays = X - centres
    rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    cos = np.clip(rays @ rays.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def _dlt(T_ca: Pose, T_cb: Pose, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Linear triangulation: the null vector of the 4x4 DLT system per point (H&Z eq. 12.2)."""
    Pa, Pb = T_ca.as_matrix()[:3], T_cb.as_matrix()[:3]
    A = np.stack([xa[:, :1] * Pa[2] - Pa[0], xa[:, 1:] * Pa[2] - Pa[1],
                  xb[:, :1] * Pb[2] - Pb[0], xb[:, 1:] * Pb[2] - Pb[1]], axis=1)  # (N, 4, 4)
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    h = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :3] / h[:, 3:]


def _gauss_newton(T_ca: Pose, T_cb: Pose, xa, xb, X) -> np.ndarray:
    """Minimise the summed squared normalised reprojection error of both views, per point."""
    X = X.copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        J_all, r_all = [], []
        for T, x in ((T_ca, xa), (T_cb, xb)):
            p = T.apply(X)
            z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
            r_all.append(p[:, :2] / z[:, None] - x)
            # d(p_xy / z)/dp = [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]], then dp/dX = R
            d = np.zeros((len(p), 2, 3))
            d[:, 0, 0] = d[:, 1, 1] = 1 / z
            d[:, :, 2] = -p[:, :2] / z[:, None] ** 2
            J_all.append(d @ T.R)
        J, r = np.concatenate(J_all, axis=1), np.concatenate(r_all, axis=1)  # (N, 4, 3), (N, 4)
        JtJ = np.einsum("nki,nkj->nij", J, J) + 1e-12 * np.eye(3)
        step = _solve_each(JtJ, np.einsum("nki,nk->ni", J, r))
        good = np.isfinite(step).all(axis=1)
        X[good] -= step[good]
    return X


def _solve_each(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) solutions of the N systems ``A[i] x = b[i]``; NaN for a singular one.

    One batched solve fails as a whole when any system is singular (a CNN flight's mission died of
    it, LinAlgError, in a Part-IBVS 119 s in: one degenerate point among the sightings); then each is
    solved alone, so the others keep exactly the values the batch gives."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full(b.shape, np.nan)
        for i, (a_i, b_i) in enumerate(zip(A, b)):
            try:
                out[i] = np.linalg.solve(a_i, b_i)
            except np.linalg.LinAlgError:
                pass
        return out


def _reprojection_px(camera: PinholeCamera, T_cam_world: Pose, X: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = T_cam_world.apply(X)
    if np.any(camera.distortion):
        proj = np.full((len(p), 2), np.nan)
        good = np.isfinite(p).all(axis=1) & (p[:, 2] > 1e-9)
        if good.any():
            proj[good] = cv2.projectPoints(p[good], np.zeros(3), np.zeros(3), camera.K,
                                           camera.distortion)[0].reshape(-1, 2)
    else:
        proj, _ = camera.project(p)
    return np.linalg.norm(proj - uv, axis=1)


def _parallax_deg(c_a, c_b, X: np.ndarray) -> np.ndarray:
    ra, rb = X - c_a, X - c_b
    cos = np.einsum("ij,ij->i", ra, rb) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
