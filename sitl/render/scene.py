"""The MuJoCo scene: ground, lights, one car, optional clutter, the drone camera.

MuJoCo's world is ENU z-up; this module converts from NED at its edge and
nothing ENU leaves it. Every car part is its own collidable geom, so renders
give exact per-pixel instance labels (``Scene.instance_of_geom``).

Camera intrinsics: MuJoCo 4.0.1 cameras accept ``resolution``, ``focalpixel``,
``principalpixel`` and ``sensorsize``, so any pinhole ``K`` (fx != fy, any
principal point) renders exactly. Measured here: MuJoCo's ``principalpixel``
is the offset of the image centre from the principal point, in OpenCV pixel
coordinates with pixel centres at integers, i.e. ``((W-1)/2 - cx, (H-1)/2 - cy)``
(tests/integration/test_render.py checks projections against renders).

Geoms in groups 0-2 are rendered; give the drone's own geoms ``group="3"`` in
``extra_worldbody_xml`` so its camera does not see them.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from config import WorldConfig  # noqa: E402
from control.geometry import R_ENU_NED, PinholeCamera, Pose, R_to_quat, rot_z  # noqa: E402

from sitl.cars.car import CarModel  # noqa: E402

CAMERA_NAME = "front"
CAR_GEOM_PREFIX = "car/"
PIXEL_PITCH_M = 3e-6  # nominal sensor pixel size; only focalpixel/resolution matter to the image
STAT_EXTENT_M = 10.0  # fixes MuJoCo's clip planes: znear, zfar = map.znear/zfar * extent
ZNEAR_M, ZFAR_M = 0.01, 400.0
GROUND_HALF_M = 200.0
SHADOW_MAP_PX = 2048  # the sun's shadow map, when it casts shadows


@dataclass(frozen=True)
class Lighting:
    """A directional sun from ``azimuth_deg`` (north toward east) at ``elevation_deg``, plus ambient."""

    azimuth_deg: float = 30.0
    elevation_deg: float = 60.0
    diffuse: float = 0.65
    ambient: float = 0.45
    headlight: float = 0.15  # diffuse light from the camera, as MuJoCo's headlight
    shadows: bool = False  # the sun casts shadows (costs a shadow-map pass per render)

    def dir_enu(self) -> np.ndarray:
        """Unit direction the light travels, in MuJoCo's ENU world."""
        az, el = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        to_light_ned = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        return R_ENU_NED @ -to_light_ned


def random_lighting(rng: np.random.Generator) -> Lighting:
    """Varied sun and ambient light for training renders."""
    return Lighting(azimuth_deg=float(rng.uniform(0, 360)), elevation_deg=float(rng.uniform(15, 85)),
                    diffuse=float(rng.uniform(0.35, 0.85)), ambient=float(rng.uniform(0.15, 0.5)),
                    headlight=float(rng.uniform(0.0, 0.3)))


@dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene and what the renderer needs to label it."""

    xml: str
    model: mujoco.MjModel
    instance_of_geom: np.ndarray  # (ngeom,) uint8: geom id -> instance label id (0: not the car)
    car: CarModel
    T_world_car: Pose  # NED world <- car frame
    camera: PinholeCamera
    camera_id: int

    def make_data(self) -> mujoco.MjData:
        """A fresh ``MjData`` with kinematics run (renders need geom poses: mj_forward)."""
        data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, data)
        return data


def build_scene(car: CarModel, car_pose_ned=(0.0, 0.0, 0.0), world_cfg: WorldConfig | None = None,
                camera: PinholeCamera | None = None, rng: np.random.Generator | None = None,
                extra_worldbody_xml: str = "", clutter: bool | None = None,
                lighting: Lighting | None = None, clutter_keepout_m: float = 4.0) -> Scene:
    """Compile a scene with ``car`` at ``car_pose_ned = (north_m, east_m, yaw_rad)``.

    ``rng`` randomises the ground colours and places clutter (clutter needs it);
    ``lighting`` None takes the sun's direction from ``world_cfg``.
    """
    world_cfg = WorldConfig() if world_cfg is None else world_cfg
    camera = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480) if camera is None else camera
    clutter = world_cfg.clutter if clutter is None else clutter
    if clutter and rng is None:
        raise ValueError("build_scene: clutter=True needs an rng (np.random.default_rng(seed))")
    if lighting is None:
        lighting = Lighting(world_cfg.light_azimuth_deg, world_cfg.light_elevation_deg, world_cfg.light_diffuse,
                            world_cfg.light_ambient, world_cfg.light_headlight, world_cfg.light_shadows)
    north, east, yaw = (float(v) for v in car_pose_ned)
    T_world_car = Pose(rot_z(yaw), (north, east, 0.0))
    body = [_camera_xml(camera), _car_xml(car, T_world_car)]
    if clutter:
        body.append(_clutter_xml(car, T_world_car, rng, clutter_keepout_m))
    body.append(extra_worldbody_xml)
    xml = _scene_xml(world_cfg, camera, lighting, rng, "\n".join(body))
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise ValueError(f"build_scene: MuJoCo rejected the scene XML: {exc}") from None
    instance_of_geom = _instance_labels(model, car)
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    return Scene(xml, model, instance_of_geom, car, T_world_car, camera, cam_id)


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(v))


def _scene_xml(world_cfg: WorldConfig, camera: PinholeCamera, light: Lighting, rng, worldbody: str) -> str:
    ground = _ground_colours(rng)
    tex = (f'<texture name="ground_tex" type="2d" builtin="checker" width="512" height="512" '
           f'rgb1="{_f(ground[0])}" rgb2="{_f(ground[1])}" mark="random" random="{ground[3]:.3g}" '
           f'markrgb="{_f(ground[2])}"/>'
           f'<material name="ground_mat" texture="ground_tex" texrepeat="{ground[4]:.3g} {ground[4]:.3g}" '
           f'reflectance="0"/>') if world_cfg.ground_texture else (
        f'<material name="ground_mat" rgba="{_f(ground[0])} 1" reflectance="0"/>')
    amb, hl = light.ambient, light.headlight
    return f"""<mujoco model="mavinspect_scene">
  <compiler angle="radian"/>
  <option timestep="{world_cfg.physics_dt_s:.6g}"/>
  <statistic extent="{STAT_EXTENT_M}" center="0 0 1"/>
  <visual>
    <quality shadowsize="{SHADOW_MAP_PX if light.shadows else 0}" offsamples="0"/>
    <global offwidth="{camera.width_px}" offheight="{camera.height_px}"/>
    <map znear="{ZNEAR_M / STAT_EXTENT_M:.6g}" zfar="{ZFAR_M / STAT_EXTENT_M:.6g}"/>
    <headlight ambient="{amb:.3g} {amb:.3g} {amb:.3g}" diffuse="{hl:.3g} {hl:.3g} {hl:.3g}" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.9 0.93 0.97"
             width="256" height="256"/>
    {tex}
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="{str(light.shadows).lower()}" pos="{_f(-25 * light.dir_enu()) if light.shadows else '0 0 50'}"
           dir="{_f(light.dir_enu())}"
           diffuse="{_f([light.diffuse] * 3)}" specular="0.15 0.15 0.15"/>
    <geom name="ground" type="plane" size="{GROUND_HALF_M} {GROUND_HALF_M} 2" material="ground_mat"
          contype="1" conaffinity="1" group="0"/>
{worldbody}
  </worldbody>
</mujoco>
"""


def _ground_colours(rng):
    """(rgb1, rgb2, mark rgb, random-mark fraction, texture repeats) of the ground."""
    if rng is None:
        return (0.42, 0.42, 0.4), (0.36, 0.37, 0.35), (0.3, 0.3, 0.28), 0.02, 250.0
    base = rng.uniform(0.15, 0.65) * np.array([1.0, 1.0, 1.0]) + rng.uniform(-0.08, 0.08, 3)
    rgb1 = np.clip(base, 0, 1)
    rgb2 = np.clip(base * rng.uniform(0.75, 0.95) + rng.uniform(-0.05, 0.05, 3), 0, 1)
    mark = np.clip(base * rng.uniform(0.5, 1.3), 0, 1)
    return tuple(rgb1), tuple(rgb2), tuple(mark), float(rng.uniform(0.0, 0.15)), float(rng.uniform(100, 500))


def _camera_xml(camera: PinholeCamera) -> str:
    """The render camera; the renderer sets its pose every frame (cam_xpos / cam_xmat)."""
    w, h = camera.width_px, camera.height_px
    ppx, ppy = (w - 1) / 2 - camera.cx, (h - 1) / 2 - camera.cy
    return (f'    <camera name="{CAMERA_NAME}" pos="0 0 1" resolution="{w} {h}" '
            f'focalpixel="{camera.fx:.9g} {camera.fy:.9g}" principalpixel="{ppx:.9g} {ppy:.9g}" '
            f'sensorsize="{w * PIXEL_PITCH_M:.9g} {h * PIXEL_PITCH_M:.9g}"/>')


def _car_xml(car: CarModel, T_world_car: Pose) -> str:
    lines = []
    for part in car.parts:
        p_enu = R_ENU_NED @ T_world_car.apply(part.pos_car_m)
        q = R_to_quat(R_ENU_NED @ T_world_car.R @ part.R_car_part)
        lines.append(f'    <geom name="{CAR_GEOM_PREFIX}{part.name}" type="{part.geom_type}" '
                     f'size="{_f(part.size)}" pos="{_f(p_enu)}" quat="{_f(q)}" rgba="{_f(part.rgba)}" '
                     f'contype="1" conaffinity="1" group="0"/>')
    return "\n".join(lines)


def _clutter_xml(car: CarModel, T_world_car: Pose, rng: np.random.Generator, keepout_m: float) -> str:
    """Random boxes and cylinders on the ground, each > ``keepout_m`` from the car's hull."""
    lines, n = [], int(rng.integers(6, 18))
    tries = 0
    while len(lines) < n and tries < 50 * n:
        tries += 1
        size = rng.uniform(0.2, 1.2, 3)
        radius = float(np.hypot(size[0], size[1]))
        ang, dist = rng.uniform(0, 2 * np.pi), rng.uniform(keepout_m + 2.5, 30.0)
        c_car = np.array([dist * np.cos(ang), dist * np.sin(ang), -size[2]])
        ground_pt = np.array([c_car[0], c_car[1], -0.5])
        if car.distance_to_hull_m(ground_pt) - radius <= keepout_m:
            continue
        p_enu = R_ENU_NED @ T_world_car.apply(c_car)
        yaw = float(rng.uniform(-np.pi, np.pi))
        rgba = (*rng.uniform(0.1, 0.9, 3), 1.0)
        kind = "box" if rng.random() < 0.6 else "cylinder"
        sz = size if kind == "box" else (size[0], size[2])
        lines.append(f'    <geom name="clutter_{len(lines)}" type="{kind}" size="{_f(sz)}" '
                     f'pos="{_f(p_enu)}" euler="0 0 {yaw:.6g}" rgba="{_f(rgba)}" '
                     f'contype="1" conaffinity="1" group="0"/>')
    return "\n".join(lines)


def _instance_labels(model: mujoco.MjModel, car: CarModel) -> np.ndarray:
    cat = car.category
    labels = np.zeros(model.ngeom, dtype=np.uint8)
    for part in car.parts:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, CAR_GEOM_PREFIX + part.name)
        labels[gid] = cat.instance_id(part.instance)
    return labels
