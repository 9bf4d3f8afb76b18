"""Pose induction: vantage poses of an unseen car from a template (sec. 5, eq. 2).

The template model (``config/templates/car_template.yaml``, written by
``python -m sitl.cars.export_template``) holds the template car's 14 keypoints and
hull in its frame Y (FRD-like: x to the headlights, y right, z down, origin on
the ground under the car's centre), and per side a *desired view*: the
keypoint pixels of the paper's desired image ``I*_s``, with the intrinsics.
The desired camera pose ``F*_Y`` of a side comes from PnP of that view
(sec. 5.2). Aligning the reconstruction X (triangulated keypoints in the
odometry world) with Y transfers it (sec. 5.4, eq. 2), ``F*_X``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from config import CameraConfig, ConfigError, config_path, from_dict, read_yaml

from .alignment import (DEFAULT_PROTOCOL, RANSAC_THRESHOLD_M, Similarity, axis_protocol_frame,
                        fit_similarity_yaw, induce_pose, longest_side_scale, refine_similarity_on_views,
                        select_rule)
from .geometry import PinholeCamera, Pose
from .pnp import solve_pnp

SIDES = ("front", "left", "right", "back")
TEMPLATE_PATH = config_path("templates/car_template.yaml")
Vec3 = tuple[float, float, float]


# --- the file's schema (checked by config.loader) ---------------------------------------------


@dataclass(frozen=True)
class DesiredViewFile:
    """One side's desired image as keypoint annotations: pixels of those in the image, and which are seen."""

    keypoints_px: dict[str, tuple[float, float]]
    visible: tuple[str, ...]
    # The camera pose the view was rendered from, T_template_cam; for tests only.
    vantage_R_template_cam: tuple[Vec3, Vec3, Vec3]
    vantage_t_template_cam_m: Vec3


@dataclass(frozen=True)
class TemplateFile:
    source: str
    camera: CameraConfig
    keypoints_m: dict[str, Vec3]
    hull_points_m: tuple[Vec3, ...]
    views: dict[str, DesiredViewFile]


# --- the model ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DesiredView:
    """A side's desired view: ``uv`` (K, 2) pixels (NaN outside the image), ``visible`` (K,) unoccluded."""

    side: str
    uv: np.ndarray
    visible: np.ndarray

    @property
    def in_image(self) -> np.ndarray:
        return np.isfinite(self.uv[:, 0])
    T_template_cam_rendered: Pose  # the pose it was rendered from (tests only)


@dataclass(frozen=True, eq=False)
class TemplateModel:
    """The template car: keypoints (K, 3) in its frame, hull points, desired views per side."""

    keypoint_names: tuple[str, ...]
    keypoints_m: np.ndarray
    hull_points_m: np.ndarray
    camera: PinholeCamera
    tilt_rad: float
    views: dict[str, DesiredView]
    source: str = ""
    _vantage_cache: dict = field(default_factory=dict, repr=False)

    @property
    def keypoints(self) -> dict[str, np.ndarray]:
        return dict(zip(self.keypoint_names, self.keypoints_m))

    @property
    def name(self) -> str:
        """The file's stem (config/templates/NAME.yaml): the library's name for it."""
        return Path(self.source).stem

    @staticmethod
    def load(path: str | Path | None = None) -> "TemplateModel":
        """Read the template YAML (default: the shipped one); errors name the file and key."""
        path = TEMPLATE_PATH if path is None else Path(path)
        data = read_yaml(path)
        f = from_dict(TemplateFile, {} if data is None else data, source=str(path))
        names = tuple(f.keypoints_m)
        for side, v in f.views.items():
            if side not in SIDES:
                raise ConfigError(str(path), f"views.{side}", f"unknown side (known: {', '.join(SIDES)})")
            unknown = (set(v.keypoints_px) | set(v.visible)) - set(names)
            if unknown:
                raise ConfigError(str(path), f"views.{side}.keypoints_px.{sorted(unknown)[0]}",
                                  "not a keypoint of keypoints_m")
        views = {side: _view(side, v, names) for side, v in f.views.items()}
        return TemplateModel(names, np.array([f.keypoints_m[n] for n in names]),
                             np.array(f.hull_points_m), PinholeCamera.from_config(f.camera),
                             float(np.radians(f.camera.tilt_deg)), views, str(path))


def _view(side: str, v: DesiredViewFile, names) -> DesiredView:
    uv = np.full((len(names), 2), np.nan)
    for i, n in enumerate(names):
        if n in v.keypoints_px:
            uv[i] = v.keypoints_px[n]
    return DesiredView(side, uv, np.array([n in v.visible for n in names]),
                       Pose(np.array(v.vantage_R_template_cam), v.vantage_t_template_cam_m))


def template_vantage_poses(template: TemplateModel, camera: PinholeCamera | None = None) -> dict[str, Pose]:
    """``F*_Y`` per side: ``T_template_cam`` by PnP (SQPnP + LM) of its desired view (sec. 5.2).

    ``camera`` is the camera the desired views' pixels are in (default: the template's own).
    Every keypoint inside the desired image is used, hidden ones too: the
    template's geometry is exact, and a side shows only ~3 unoccluded keypoints.
    """
    camera = template.camera if camera is None else camera
    key = (camera.width_px, camera.height_px, *camera.K.ravel(), *camera.distortion)
    if key not in template._vantage_cache:
        out = {}
        for side, view in template.views.items():
            res = solve_pnp(camera, template.keypoints_m[view.in_image], view.uv[view.in_image])
            out[side] = res.T_obj_cam
        template._vantage_cache[key] = out
    return dict(template._vantage_cache[key])


# --- induction -----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Induction:
    """The template placed on the reconstruction and the vantage poses it induces, world frame."""

    T_world_template: Pose  # rigid part; a template point p maps to scale * R p + t
    scale: float
    vantage_T_world_cam: dict[str, Pose]
    residual_m: float  # RMS distance of the inlier keypoints to the placed template's
    inliers: dict[str, bool]
    hull_world_m: np.ndarray  # (M, 3) the scaled template hull in the world
    method: str
    template: TemplateModel | None = None  # the template placed (a library member: control/template_library.py)

    def template_to_world(self, p_template) -> np.ndarray:
        return self.scale * np.asarray(p_template, dtype=float) @ self.T_world_template.R.T \
            + self.T_world_template.t


def induce_vantage_poses(points_world: dict[str, np.ndarray], template: TemplateModel,
                         camera: PinholeCamera | None = None,
                         method: Literal["similarity", "axis"] = "similarity",
                         rng: np.random.Generator | None = None, protocol=DEFAULT_PROTOCOL,
                         threshold_m: float = RANSAC_THRESHOLD_M, views=None,
                         weights: dict[str, float] | None = None) -> Induction:
    """Vantage camera poses ``F*_X`` in the world from reconstructed keypoints (sec. 5.4, eq. 2).

    ``points_world`` maps keypoint names to triangulated world points (pass
    more as more of the car is seen). ``method``: "similarity" (the
    gravity-constrained RANSAC fit over all keypoints; the default, chosen by
    ``python -m sitl.cars.bench_induction``) or "axis" (the paper's protocol).
    ``views``: optionally the stereo views the points came from, as
    ``[(T_world_cam, {name: uv_px}), ...]`` in the drone's ``camera`` (default:
    the template's, undistorted); the similarity is then refined on their
    pixels (:func:`control.alignment.refine_similarity_on_views`). The desired
    views are always solved in the template's own camera, the one they were
    annotated in. ``weights``: optionally ``{name: weight >= 0}`` of the similarity
    fit (missing names weigh 1), e.g. by triangulation parallax so that points
    from a short baseline count less. Raises ValueError when the points cannot
    place the template.
    """
    unknown = set(points_world) - set(template.keypoint_names)
    if unknown:
        raise ValueError(f"induce_vantage_poses: unknown keypoints {sorted(unknown)}")
    names = [n for n in template.keypoint_names if n in points_world]
    src = np.array([template.keypoints[n] for n in names]).reshape(-1, 3)
    dst = np.array([points_world[n] for n in names], dtype=float).reshape(-1, 3)
    if method == "similarity":
        w = None if weights is None else np.array([float(weights.get(n, 1.0)) for n in names])
        sim = fit_similarity_yaw(src, dst, weights=w, ransac=True, rng=rng, threshold_m=threshold_m)
        if views:
            uvs = [(T, np.array([uv.get(n, (np.nan, np.nan)) for n in names], dtype=float))
                   for T, uv in views]
            sim = refine_similarity_on_views(sim, src, dst, uvs, camera or template.camera)
        T_v_X, T_v_Y, scale = Pose(sim.R, sim.t).inverse(), Pose.identity(), sim.scale
    elif method == "axis":
        T_v_X, T_v_Y, scale = _axis_alignment(points_world, template, protocol)
    else:
        raise ValueError(f"induce_vantage_poses: method must be 'similarity' or 'axis', got {method!r}")
    vantages = {side: induce_pose(T_v_X, T_v_Y, F_Y, scale)  # eq. 2
                for side, F_Y in template_vantage_poses(template).items()}
    T_world_template = T_v_X.inverse() @ Pose(T_v_Y.R, scale * T_v_Y.t)
    placed = Similarity(scale, T_world_template.yaw, T_world_template.t, np.ones(len(names), bool), 0.0)
    err = np.linalg.norm(placed.apply(src) - dst, axis=1)
    inl = err <= threshold_m if method == "axis" else sim.inliers
    hull = placed.apply(template.hull_points_m)
    resid = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float("inf")
    return Induction(Pose(placed.R, placed.t), scale, vantages, resid,
                     dict(zip(names, map(bool, inl))), hull, method, template)


def _axis_alignment(points_world, template: TemplateModel, protocol) -> tuple[Pose, Pose, float]:
    """``vT_X``, ``vT_Y`` and the scale by the axis protocol (sec. 5.4)."""
    rule = select_rule(points_world, protocol)
    if rule is None:
        raise ValueError(f"induce_vantage_poses: no axis rule fits the keypoints {sorted(points_world)}")
    T_X_v = axis_protocol_frame(points_world, [rule])
    T_Y_v = axis_protocol_frame(template.keypoints, [rule])
    if T_X_v is None or T_Y_v is None:
        raise ValueError(f"induce_vantage_poses: axis rule {rule} is degenerate on these keypoints")
    scale = longest_side_scale(points_world, template.keypoints)
    return T_X_v.inverse(), T_Y_v.inverse(), scale
