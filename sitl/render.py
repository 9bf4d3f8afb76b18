"""Off-screen renders of a :class:`sitl.scene.Scene`: RGB, instance labels, depth.

The camera pose comes in as ``T_world_cam``: the optical frame (x right, y down,
z forward) in the NED world, as ``control.geometry.T_world_cam`` returns it.
MuJoCo cameras look along their -z with y up, so
``R_enu_mjcam = R_ENU_NED @ R_world_cam @ diag(1, -1, -1)``; the renderer writes
that into ``data.cam_xpos`` / ``data.cam_xmat`` just before ``update_scene``, so
no kinematics run and the physics state is untouched.

Depth is metres along the optical axis (the optical-frame z), ``inf`` where
nothing was hit (sky). Labels are the instance ids of ``config/categories/car.yaml``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from control.geometry import R_ENU_NED, PinholeCamera, Pose  # noqa: E402

from .scene import Scene  # noqa: E402

R_OPTICAL_MJCAM = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera axes (x right, y up, -z forward) in optical
RENDERED_GROUPS = (1, 1, 1, 0, 0, 0)  # geom groups 0-2 are seen; the drone's own geoms go in 3+
WHAT = ("rgb", "labels", "depth")
# A face keypoint seen more obliquely than this (angle between its normal and the view ray) is hidden.
MAX_VIEW_ANGLE_DEG = 80.0


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One render; a field is None when it was not asked for."""

    rgb: np.ndarray | None  # (H, W, 3) uint8
    labels: np.ndarray | None  # (H, W) uint8 instance ids
    depth: np.ndarray | None  # (H, W) float32, optical z in metres, inf where nothing
    T_world_cam: Pose


class SceneRenderer:
    """Renders a scene from an arbitrary camera pose; reuse one per scene (it owns a GL context)."""

    def __init__(self, scene: Scene, camera: PinholeCamera | None = None):
        camera = scene.camera if camera is None else camera
        if (camera.width_px, camera.height_px) != (scene.camera.width_px, scene.camera.height_px) \
                or not np.allclose(camera.K, scene.camera.K):
            raise ValueError("SceneRenderer: camera differs from the one the scene was built with "
                             f"(K={camera.K.tolist()} vs {scene.camera.K.tolist()}); rebuild the scene")
        self.scene, self.camera = scene, camera
        self._renderer = mujoco.Renderer(scene.model, camera.height_px, camera.width_px)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = RENDERED_GROUPS
        m = scene.model
        self._far_m = float(m.vis.map.zfar * m.stat.extent)

    def place_camera(self, data: mujoco.MjData, T_world_cam: Pose) -> None:
        """Write the camera pose into ``data`` (only the camera's own fields)."""
        cid = self.scene.camera_id
        data.cam_xpos[cid] = R_ENU_NED @ T_world_cam.t
        data.cam_xmat[cid] = (R_ENU_NED @ T_world_cam.R @ R_OPTICAL_MJCAM).ravel()

    def render(self, data: mujoco.MjData, T_world_cam: Pose, what=WHAT) -> RenderedFrame:
        """Render the scene in state ``data`` from ``T_world_cam`` (NED, optical frame).

        ``data`` must have had kinematics run (``mj_forward``/``mj_step``, or
        ``Scene.make_data()``); otherwise every geom sits at the origin.
        """
        unknown = set(what) - set(WHAT)
        if unknown:
            raise ValueError(f"render: unknown outputs {sorted(unknown)} (known: {', '.join(WHAT)})")
        self.place_camera(data, T_world_cam)
        r = self._renderer
        r.update_scene(data, camera=self.scene.camera_id, scene_option=self._option)
        rgb = labels = depth = None
        if "rgb" in what:
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
            rgb = r.render()
        if "labels" in what:
            r.disable_depth_rendering()
            r.enable_segmentation_rendering()
            labels = self._labels(r.render())
            r.disable_segmentation_rendering()
        if "depth" in what:
            r.enable_depth_rendering()
            depth = r.render().astype(np.float32)
            depth[depth >= 0.98 * self._far_m] = np.inf  # the far plane reads ~0.2 % short
            r.disable_depth_rendering()
        return RenderedFrame(rgb, labels, depth, T_world_cam)

    def _labels(self, seg: np.ndarray) -> np.ndarray:
        ids, types = seg[..., 0], seg[..., 1]
        is_geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
        return np.where(is_geom, self.scene.instance_of_geom[np.clip(ids, 0, None)], 0).astype(np.uint8)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def raycast_pixels(scene: Scene, T_world_cam: Pose, uv, camera: PinholeCamera | None = None,
                   data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Instance labels and optical depth at pixels ``uv`` (N, 2), by MuJoCo ray casting.

    Rays go through the pixel centres of ``camera`` (PinholeCamera.backproject);
    no GL is needed. Depth is inf where nothing is hit. Renders agree with this
    pixel for pixel (tests/test_render.py), which checks the intrinsics.
    """
    camera = scene.camera if camera is None else camera
    data = scene.make_data() if data is None else data
    d_cam = camera.backproject(np.atleast_2d(uv), 1.0)
    d_enu = d_cam @ (R_ENU_NED @ T_world_cam.R).T
    norm = np.linalg.norm(d_enu, axis=1)
    n = len(d_enu)
    geomid, dist = np.zeros(n, np.int32), np.zeros(n)
    mujoco.mj_multiRay(scene.model, data, R_ENU_NED @ T_world_cam.t, (d_enu / norm[:, None]).ravel(),
                       np.array(RENDERED_GROUPS, np.uint8), 1, -1, geomid, dist, None, n, 1e9)
    hit = geomid >= 0
    labels = np.where(hit, scene.instance_of_geom[np.clip(geomid, 0, None)], 0).astype(np.uint8)
    return labels, np.where(hit, dist / norm, np.inf)


def keypoints_in_camera(scene: Scene, T_world_cam: Pose) -> np.ndarray:
    """(14, 3) keypoints in the optical frame, in the category's order."""
    p_world = scene.T_world_car.apply(scene.car.keypoint_array_car_m())
    return T_world_cam.inverse().apply(p_world)


def project_keypoints(scene: Scene, T_world_cam: Pose, camera: PinholeCamera | None = None,
                      depth: np.ndarray | None = None,
                      data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth keypoints: pixels ``uv`` (14, 2) and ``visible`` (14,).

    Visible = in front of the camera, inside the image, its face turned toward
    the camera (less than ``MAX_VIEW_ANGLE_DEG`` from its normal; mirrors are
    seen from every side), and not occluded: the rendered ``depth`` at the
    keypoint's pixel is no nearer than the keypoint's optical z minus its
    tolerance (``CarModel.keypoint_tolerance_m``). Without ``depth``, occlusion
    is decided by casting MuJoCo rays to each keypoint, in state ``data``
    (default: the scene at rest, ``Scene.make_data()``; pass the live data when
    moving bodies such as the drone matter). Behind the camera, ``uv`` is NaN.
    """
    camera = scene.camera if camera is None else camera
    p_cam = keypoints_in_camera(scene, T_world_cam)
    uv, in_front = camera.project(p_cam)
    visible = in_front & camera.in_image(np.nan_to_num(uv, nan=-1e9)) & _facing(scene, T_world_cam)
    tol = np.array([scene.car.keypoint_tolerance_m[n] for n in scene.car.category.keypoint_names])
    if depth is not None:
        if depth.shape != (camera.height_px, camera.width_px):
            raise ValueError(f"project_keypoints: depth shape {depth.shape} does not match the camera")
        for k in np.flatnonzero(visible):
            u, v = (int(round(c)) for c in uv[k])
            visible[k] = depth[v, u] >= p_cam[k, 2] - tol[k]
    else:
        visible &= _unoccluded_by_rays(scene, T_world_cam, p_cam, tol, data)
    return uv, visible


def _facing(scene: Scene, T_world_cam: Pose) -> np.ndarray:
    """(14,) whether each keypoint's face is turned toward the camera."""
    car = scene.car
    names = car.category.keypoint_names
    p_world = scene.T_world_car.apply(car.keypoint_array_car_m())
    n_world = np.stack([car.keypoint_normals_car[n] for n in names]) @ scene.T_world_car.R.T
    to_cam = T_world_cam.t - p_world
    cos = np.einsum("ij,ij->i", n_world, to_cam) / np.linalg.norm(to_cam, axis=1)
    omni = np.linalg.norm(n_world, axis=1) < 0.5
    return omni | (cos > np.cos(np.radians(MAX_VIEW_ANGLE_DEG)))


def _unoccluded_by_rays(scene: Scene, T_world_cam: Pose, p_cam: np.ndarray, tol: np.ndarray,
                        data: mujoco.MjData | None) -> np.ndarray:
    m, d = scene.model, (scene.make_data() if data is None else data)
    origin = R_ENU_NED @ T_world_cam.t
    groups = np.array(RENDERED_GROUPS, dtype=np.uint8)
    geomid = np.zeros(1, dtype=np.int32)
    out = np.ones(len(p_cam), dtype=bool)
    for k, p in enumerate(T_world_cam.apply(p_cam)):
        vec = R_ENU_NED @ p - origin
        dist = float(np.linalg.norm(vec))
        hit = mujoco.mj_ray(m, d, origin, vec / dist, groups, 1, -1, geomid)
        # a hit nearer than the keypoint by more than its tolerance (scaled to the ray) occludes it
        scale = dist / max(p_cam[k, 2], 1e-9)
        out[k] = hit < 0 or hit >= dist - tol[k] * scale
    return out
