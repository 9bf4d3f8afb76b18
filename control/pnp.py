"""Camera pose from 2D-3D correspondences: the desired pose estimation (sec. 5.2, eq. 1).

eq. 1: ``min_{R,t} sum_i || K (R X_i + t) - x_i ||^2`` subject to ``R^T R = I``.
The paper uses ASPnP (a globally optimal Groebner-basis solver); we use
OpenCV's SQPnP (Terzakis & Lourakis, ECCV 2020), also globally optimal for
n >= 3 points, planar or not. With ``ransac`` the pose comes from
``cv2.solvePnPRansac`` with SQPnP on the samples (for noisy detections with
outliers); the result is then refined on the inliers by Levenberg-Marquardt
(``cv2.solvePnPRefineLM``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import PinholeCamera, Pose

MIN_POINTS = 4  # SQPnP needs 3; a fourth removes the P3P ambiguity
RANSAC_THRESHOLD_PX = 4.0
RANSAC_ITERATIONS = 200
RANSAC_CONFIDENCE = 0.999


@dataclass(frozen=True, eq=False)
class PnpResult:
    """``T_cam_obj``: the object frame in the camera (optical) frame."""

    T_cam_obj: Pose
    inliers: np.ndarray  # (N,) bool
    reprojection_px: float  # RMS reprojection error over the inliers

    @property
    def T_obj_cam(self) -> Pose:
        """The camera's pose in the object frame (a vantage pose when the object is the template)."""
        return self.T_cam_obj.inverse()


def solve_pnp(camera: PinholeCamera, points_obj, uv, ransac: bool = False,
              rng: np.random.Generator | None = None,
              ransac_threshold_px: float = RANSAC_THRESHOLD_PX) -> PnpResult:
    """Solve eq. 1 for ``T_cam_obj`` from ``points_obj`` (N, 3) and their pixels ``uv`` (N, 2).

    Rows with non-finite values are ignored (reported as outliers). ``rng``
    seeds OpenCV's RANSAC (cv2's global RNG) for repeatable results.
    Raises ValueError with fewer than :data:`MIN_POINTS` usable points or when
    no pose is found.
    """
    obj = np.asarray(points_obj, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(obj) != len(img):
        raise ValueError(f"solve_pnp: {len(obj)} object points but {len(img)} pixels")
    usable = np.isfinite(obj).all(axis=1) & np.isfinite(img).all(axis=1)
    idx = np.flatnonzero(usable)
    if len(idx) < MIN_POINTS:
        raise ValueError(f"solve_pnp: need >= {MIN_POINTS} finite correspondences, got {len(idx)}")
    o, p = np.ascontiguousarray(obj[idx]), np.ascontiguousarray(img[idx])
    K, dist = camera.K, camera.distortion
    if ransac:
        if rng is not None:
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        found, rvec, tvec, inl = cv2.solvePnPRansac(
            o, p, K, dist, iterationsCount=RANSAC_ITERATIONS, reprojectionError=ransac_threshold_px,
            confidence=RANSAC_CONFIDENCE, flags=cv2.SOLVEPNP_SQPNP)
        if not found or inl is None or len(inl) < MIN_POINTS:
            raise ValueError("solve_pnp: RANSAC found no pose with enough inliers")
        keep = np.zeros(len(idx), bool)
        keep[np.asarray(inl).ravel()] = True
    else:
        found, rvec, tvec = cv2.solvePnP(o, p, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if not found:
            raise ValueError("solve_pnp: SQPnP found no pose")
        keep = np.ones(len(idx), bool)
    rvec, tvec = cv2.solvePnPRefineLM(o[keep], p[keep], K, dist, rvec.copy(), tvec.copy())
    if ransac:  # re-select inliers at the refined pose
        err = _errors_px(o, p, camera, rvec, tvec)
        keep = err <= ransac_threshold_px
        if keep.sum() < MIN_POINTS:
            raise ValueError("solve_pnp: too few inliers after refinement")
        rvec, tvec = cv2.solvePnPRefineLM(o[keep], p[keep], K, dist, rvec, tvec)
    err = _errors_px(o, p, camera, rvec, tvec)
    inliers = np.zeros(len(obj), bool)
    inliers[idx[keep]] = True
    T = Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())
    return PnpResult(T, inliers, float(np.sqrt(np.mean(err[keep] ** 2))))


def _errors_px(obj, img, camera: PinholeCamera, rvec, tvec) -> np.ndarray:
    proj = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.distortion)[0].reshape(-1, 2)
    return np.linalg.norm(proj - img, axis=1)
