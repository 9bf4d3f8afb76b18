"""Off-screen renders of a :class:`sitl.render.scene.Scene`: RGB, instance labels, depth.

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

import threading  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import gl_context  # noqa: E402

from control.geometry import R_ENU_NED, PinholeCamera, Pose  # noqa: E402

from sitl.render.scene import Scene  # noqa: E402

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


_THREAD = threading.local()


def _thread_gl_context():
    """The calling thread's GL context, made once and shared by its renderers.

    A fresh context costs ~140 ms for MuJoCo's first MjrContext (shader
    compilation); later MjrContexts in the same context take ~15 ms. MuJoCo draws
    into its own offscreen framebuffer, so the (surfaceless EGL) context has no size.
    """
    gl = getattr(_THREAD, "gl", None)
    if gl is None:
        gl = _THREAD.gl = gl_context.GLContext(64, 64)
    gl.make_current()
    return gl


class SceneRenderer:
    """Renders a scene from an arbitrary camera pose; reuse one per scene. Use (and close) it
    on the thread that made it: its GL objects live in that thread's GL context.

    Two GL passes at most: a normal one for RGB, and a segmentation one
    (``mjRND_SEGMENT | mjRND_IDCOLOR``, no skybox) read back as labels and depth
    together; its colours are geom segment ids, mapped to instance labels
    through ``Scene.instance_of_geom``.
    """

    def __init__(self, scene: Scene, camera: PinholeCamera | None = None):
        camera = scene.camera if camera is None else camera
        if (camera.width_px, camera.height_px) != (scene.camera.width_px, scene.camera.height_px) \
                or not np.allclose(camera.K, scene.camera.K):
            raise ValueError("SceneRenderer: camera differs from the one the scene was built with "
                             f"(K={camera.K.tolist()} vs {scene.camera.K.tolist()}); rebuild the scene")
        self.scene, self.camera = scene, camera
        m, w, h = scene.model, camera.width_px, camera.height_px
        self._gl = _thread_gl_context()
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scn = mujoco.MjvScene(m, maxgeom=10000)
        self._rect = mujoco.MjrRect(0, 0, w, h)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = RENDERED_GROUPS
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = scene.camera_id
        near, far = np.float32(m.vis.map.znear * m.stat.extent), np.float32(m.vis.map.zfar * m.stat.extent)
        # glFrustum's depth mapping in MuJoCo's reversed-Z mode, undone as mujoco.Renderer does
        self._c = np.float64(np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5))
        self._d = np.float64(np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near)))
        self._far_m = float(far)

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
        if self._ctx is None:
            raise RuntimeError("SceneRenderer: render after close")
        self._gl.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)  # ours, not a sibling's
        self.place_camera(data, T_world_cam)
        mujoco.mjv_updateScene(self.scene.model, data, self._option, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scn)
        rgb = labels = depth = None
        if "rgb" in what:
            rgb = self._rgb_pass()
        if "labels" in what or "depth" in what:
            labels, depth = self._segment_pass("labels" in what, "depth" in what)
        return RenderedFrame(rgb, labels, depth, T_world_cam)

    def _rgb_pass(self) -> np.ndarray:
        rgb = np.empty((self.camera.height_px, self.camera.width_px, 3), np.uint8)
        mujoco.mjr_render(self._rect, self._scn, self._ctx)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._ctx)
        return np.ascontiguousarray(rgb[::-1])  # GL rows run bottom-up

    def _segment_pass(self, want_labels: bool, want_depth: bool):
        """Labels and depth from one segmentation render (no skybox there, so sky depth is far)."""
        h, w = self.camera.height_px, self.camera.width_px
        seg = np.empty((h, w, 3), np.uint8) if want_labels else None
        raw = np.empty((h, w), np.float32) if want_depth else None
        flags = self._scn.flags
        saved = flags.copy()
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(self._rect, self._scn, self._ctx)
            mujoco.mjr_readPixels(seg, raw, self._rect, self._ctx)
        finally:
            np.copyto(flags, saved)
        labels = depth = None
        if want_labels:
            segid = seg[::-1].astype(np.int32)
            segid = segid[..., 0] | (segid[..., 1] << 8) | (segid[..., 2] << 16)
            labels = self._segid_to_instance()[np.minimum(segid, self._scn.ngeom + 1)]
        if want_depth:
            depth = (self._d / (raw[::-1].astype(np.float64) + self._c)).astype(np.float32)
            depth[depth >= 0.98 * self._far_m] = np.inf  # the far plane reads ~0.2 % short
        return labels, depth

    def _segid_to_instance(self) -> np.ndarray:
        """Lookup table: segmentation colour id (segid + 1; 0 = nothing) -> instance label."""
        lut = np.zeros(self._scn.ngeom + 2, np.uint8)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for g in self._scn.geoms[:self._scn.ngeom]:
            if g.segid >= 0 and g.objtype == geom_type and g.objid >= 0:
                lut[g.segid + 1] = self.scene.instance_of_geom[g.objid]
        return lut

    def close(self) -> None:
        """Free this renderer's GL objects, in the GL context they were made in."""
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx is not None:
            self._gl.make_current()
            ctx.free()

    def __del__(self):
        # An MjrContext left to the garbage collector frees its GL objects in whatever
        # context is current then, which can corrupt another context's: free ours first.
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def raycast_pixels(scene: Scene, T_world_cam: Pose, uv, camera: PinholeCamera | None = None,
                   data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Instance labels and optical depth at pixels ``uv`` (N, 2), by MuJoCo ray casting.

    Rays go through the pixel centres of ``camera`` (PinholeCamera.backproject);
    no GL is needed. Depth is inf where nothing is hit. Renders agree with this
    pixel for pixel (tests/integration/test_render.py), which checks the intrinsics.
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
