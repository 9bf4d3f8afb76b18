"""Rigid transforms, frame conventions and the pinhole camera.

The rule, once: ``T_a_b`` is the pose of frame b expressed in frame a; it maps
points in b to points in a, ``p_a = T_a_b @ p_b``, and composes as
``T_a_c = T_a_b @ T_b_c``. Rotations follow the same rule (``R_a_b``).

Frames used across the project:
- local world: NED (x north, y east, z down), metres, as MAVLink LOCAL_POSITION_NED;
- body: FRD (x forward, y right, z down);
- camera: optical (x right, y down, z forward), as OpenCV;
- MuJoCo's world (inside ``sitl`` only): ENU (x east, y north, z up).
Yaw is about NED's down axis, from north toward east, in radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# --- rotations -----------------------------------------------------------------------------


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def euler_to_R(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Aerospace ZYX Euler angles to ``R_world_body`` (world NED, body FRD)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def R_to_euler(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_R`: (roll, pitch, yaw) in radians."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def yaw_of(R: np.ndarray) -> float:
    """Heading of a body whose x axis is ``R[:, 0]`` (NED: 0 north, pi/2 east)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def quat_to_R(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) to a rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(R, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.empty(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q, dtype=float)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(w) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle) to a rotation matrix."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w)
    K = skew(w)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_exp` (angle in [0, pi])."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    if th < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    if np.pi - th < 1e-6:  # near pi: axis from the symmetric part
        B = (R + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(B), 0, None))
        i = int(np.argmax(axis))
        axis = B[i] / np.sqrt(B[i, i])
        return axis / np.linalg.norm(axis) * th
    return th / (2 * np.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


# --- SE(3) ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform ``T_a_b``: rotation ``R`` (3x3) and translation ``t`` (3,)."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float).reshape(3))

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(T: np.ndarray) -> "Pose":
        T = np.asarray(T, dtype=float)
        return Pose(T[:3, :3], T[:3, 3])

    @staticmethod
    def from_yaw(yaw: float, t=(0.0, 0.0, 0.0)) -> "Pose":
        """A pose rotated by ``yaw`` about the down (z) axis, at ``t``."""
        return Pose(rot_z(yaw), t)

    def as_matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    def inverse(self) -> "Pose":
        return Pose(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other):
        if isinstance(other, Pose):
            return Pose(self.R @ other.R, self.R @ other.t + self.t)
        return self.apply(other)

    def apply(self, points) -> np.ndarray:
        """Map points (3,) or (N, 3) from frame b into frame a."""
        p = np.asarray(points, dtype=float)
        return p @ self.R.T + self.t

    @property
    def yaw(self) -> float:
        return yaw_of(self.R)

    def __repr__(self) -> str:
        r, p, y = np.degrees(R_to_euler(self.R))
        return f"Pose(t={np.round(self.t, 4).tolist()}, rpy_deg=({r:.2f}, {p:.2f}, {y:.2f}))"


def twist_transform(T_a_b: Pose) -> np.ndarray:
    """6x6 matrix mapping a twist (v, w) of a rigid body expressed in b to one in a.

    For a body carrying frames a and b, ``[v_a; w_a] = V_a_b @ [v_b; w_b]`` with
    ``V_a_b = [[R, [t]x R], [0, R]]`` (ViSP's ``cVe``).
    """
    V = np.zeros((6, 6))
    V[:3, :3] = T_a_b.R
    V[:3, 3:] = skew(T_a_b.t) @ T_a_b.R
    V[3:, 3:] = T_a_b.R
    return V


# --- frame conventions ---------------------------------------------------------------------

# NED <-> ENU (MuJoCo's world inside sitl): swap x/y, negate z. It is its own inverse.
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_NED_ENU = R_ENU_NED.T
# FRD body <-> FLU body (ROS / MuJoCo bodies): negate y and z.
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])
# Camera optical axes expressed in FRD: optical x = right (FRD y), y = down (FRD z), z = forward.
R_FRD_OPTICAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def ned_to_enu(p_ned) -> np.ndarray:
    return np.asarray(p_ned, dtype=float) @ R_ENU_NED.T


def enu_to_ned(p_enu) -> np.ndarray:
    return np.asarray(p_enu, dtype=float) @ R_NED_ENU.T


def pose_ned_to_enu(T_ned_b: Pose) -> Pose:
    """A pose in the NED world with an FRD-like body, as an ENU-world pose of an FLU body."""
    return Pose(R_ENU_NED @ T_ned_b.R @ R_FLU_FRD.T, R_ENU_NED @ T_ned_b.t)


def pose_enu_to_ned(T_enu_b: Pose) -> Pose:
    """Inverse of :func:`pose_ned_to_enu`."""
    return Pose(R_NED_ENU @ T_enu_b.R @ R_FLU_FRD, R_NED_ENU @ T_enu_b.t)


def R_body_cam(tilt_rad: float) -> np.ndarray:
    """Rotation of the optical frame in body FRD for a camera tilted down by ``tilt_rad``."""
    return rot_y(-tilt_rad) @ R_FRD_OPTICAL


def T_world_cam(T_world_body: Pose, tilt_rad: float, position_body_m=(0.0, 0.0, 0.0),
                stabilised: bool = True) -> Pose:
    """Camera pose in the world for a front camera on the body.

    A roll/pitch-stabilised mount keeps only the body's yaw; a fixed mount
    follows the full attitude. The mount's centre is at ``position_body_m``
    (FRD) either way, with the offset rotated by yaw only when stabilised.
    """
    R_wb = rot_z(T_world_body.yaw) if stabilised else T_world_body.R
    T_w_mount = Pose(R_wb, T_world_body.t + R_wb @ np.asarray(position_body_m, dtype=float))
    return T_w_mount @ Pose(R_body_cam(tilt_rad), np.zeros(3))


# --- pinhole camera ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """Intrinsics ``K`` and OpenCV distortion; pixel centres at integer coordinates."""

    K: np.ndarray
    width_px: int
    height_px: int
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        object.__setattr__(self, "distortion", np.asarray(self.distortion, dtype=float).ravel())

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @staticmethod
    def from_intrinsics(fx, fy, cx, cy, width_px, height_px, distortion=(0, 0, 0, 0, 0)):
        return PinholeCamera(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]),
                             int(width_px), int(height_px), np.asarray(distortion, dtype=float))

    @staticmethod
    def from_config(cfg) -> "PinholeCamera":
        """From a :class:`config.CameraConfig` (its calibration file wins when set)."""
        if cfg.calibration_file:
            return PinholeCamera.from_opencv_yaml(cfg.calibration_file)
        return PinholeCamera.from_intrinsics(cfg.fx_px, cfg.fy_px, cfg.cx_px, cfg.cy_px,
                                             cfg.width_px, cfg.height_px, cfg.distortion)

    @staticmethod
    def from_opencv_yaml(path: str | Path) -> "PinholeCamera":
        """Read an OpenCV calibration file (``cv2.FileStorage`` YAML or ROS camera_info YAML)."""
        from .camera_io import load_calibration

        return load_calibration(path)

    @property
    def hfov_rad(self) -> float:
        return 2 * float(np.arctan2(self.width_px / 2, self.fx))

    @property
    def vfov_rad(self) -> float:
        return 2 * float(np.arctan2(self.height_px / 2, self.fy))

    def normalise(self, uv) -> np.ndarray:
        """Pixels (N, 2) to normalised image coordinates ((u - cx) / fx, (v - cy) / fy)."""
        uv = np.asarray(uv, dtype=float)
        return np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)

    def project(self, p_cam) -> tuple[np.ndarray, np.ndarray]:
        """Project optical-frame points (N, 3) to pixels (N, 2); also returns ``z > 0``.

        Distortion is ignored here (the simulator renders ideal pinhole images);
        use OpenCV's ``projectPoints`` for a real lens.
        """
        p = np.atleast_2d(np.asarray(p_cam, dtype=float))
        z = p[:, 2]
        in_front = z > 1e-9
        zs = np.where(in_front, z, np.nan)
        uv = np.stack([self.fx * p[:, 0] / zs + self.cx, self.fy * p[:, 1] / zs + self.cy], -1)
        return uv, in_front

    def backproject(self, uv, depth) -> np.ndarray:
        """Pixels (N, 2) at optical depth ``depth`` (z, metres; scalar or (N,)) to points (N, 3)."""
        xy = self.normalise(np.atleast_2d(uv))
        d = np.broadcast_to(np.asarray(depth, dtype=float), xy.shape[:-1])
        return np.stack([xy[..., 0] * d, xy[..., 1] * d, d], -1)

    def in_image(self, uv) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        return ((uv[..., 0] >= -0.5) & (uv[..., 0] < self.width_px - 0.5)
                & (uv[..., 1] >= -0.5) & (uv[..., 1] < self.height_px - 0.5))
