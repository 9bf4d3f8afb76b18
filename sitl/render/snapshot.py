"""One picture of what the drone's camera sees: ``mavinspect sim snapshot``.

The car sits at the local NED origin with yaw 0; the drone is level at the
given position and yaw; the camera follows ``sim_cfg.camera`` (tilt, mount,
position on the body), through ``control.geometry.T_world_cam``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from config import SimConfig, load_sim_config
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z

from sitl.cars.car import build_car, load_car
from sitl.render.render import SceneRenderer, project_keypoints
from sitl.render.scene import build_scene

# One colour (RGB) per instance id of config/categories/car.yaml.
INSTANCE_COLOURS_RGB = np.array([
    (0, 0, 0), (230, 25, 75), (66, 135, 245), (60, 180, 75), (0, 130, 80), (110, 220, 110),
    (30, 100, 40), (255, 225, 25), (245, 130, 48), (145, 30, 180), (240, 50, 230),
    (70, 240, 240), (0, 128, 128)], dtype=np.uint8)


def snapshot_camera_pose(pose, sim_cfg: SimConfig) -> Pose:
    """``T_world_cam`` of a level drone at ``pose = (north_m, east_m, down_m, yaw_deg)``."""
    north, east, down, yaw_deg = (float(v) for v in pose)
    cam = sim_cfg.camera
    T_world_body = Pose(rot_z(np.radians(yaw_deg)), (north, east, down))
    return T_world_cam(T_world_body, np.radians(cam.tilt_deg), cam.position_body_m,
                       stabilised=cam.mount == "stabilised")


def write_snapshot(car: str, pose: tuple[float, float, float, float], out: Path, overlay: bool = False,
                   sim_cfg: SimConfig | None = None, seed: int = 0) -> Path:
    """Render the camera view of a drone at ``pose`` near ``car`` and write a PNG to ``out``.

    ``overlay`` blends a colour per instance label and marks the visible
    keypoints with their names. Raises ValueError for a pose inside the car's
    hull or below the ground.
    """
    sim_cfg = load_sim_config() if sim_cfg is None else sim_cfg
    if len(pose) != 4:
        raise ValueError(f"pose must be (north_m, east_m, down_m, yaw_deg), got {pose!r}")
    model = build_car(load_car(car))
    position = np.array(pose[:3], dtype=float)
    if position[2] >= 0.0:
        raise ValueError(f"pose down_m = {position[2]:g} is at or below the ground (NED: up is negative)")
    clearance_m = float(model.distance_to_hull_m(position))  # car at the origin, yaw 0
    if clearance_m <= 0.0:
        raise ValueError(f"pose {tuple(pose)} is inside the car's hull ({-clearance_m:.2f} m deep)")
    camera = PinholeCamera.from_config(sim_cfg.camera)
    scene = build_scene(model, (0.0, 0.0, 0.0), sim_cfg.world, camera, rng=np.random.default_rng(seed))
    T_wc = snapshot_camera_pose(pose, sim_cfg)
    with SceneRenderer(scene) as renderer:
        frame = renderer.render(scene.make_data(), T_wc)
    image = frame.rgb
    if overlay:
        uv, visible = project_keypoints(scene, T_wc, camera, depth=frame.depth)
        image = draw_overlay(image, frame.labels, uv, visible, model.category.keypoint_names)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"could not write {out} (is the extension an image type, e.g. .png?)")
    return out


def draw_overlay(rgb: np.ndarray, labels: np.ndarray, uv: np.ndarray, visible: np.ndarray,
                 names, alpha: float = 0.45) -> np.ndarray:
    """RGB with instance colours blended in and visible keypoints drawn and named."""
    colours = INSTANCE_COLOURS_RGB[np.clip(labels, 0, len(INSTANCE_COLOURS_RGB) - 1)]
    mask = (labels > 0)[..., None]
    out = np.where(mask, (1 - alpha) * rgb + alpha * colours, rgb).astype(np.uint8)
    out = np.ascontiguousarray(out)
    for k in np.flatnonzero(visible):
        u, v = (int(round(c)) for c in uv[k])
        cv2.circle(out, (u, v), 4, (255, 255, 255), -1)
        cv2.circle(out, (u, v), 4, (0, 0, 0), 1)
        cv2.putText(out, names[k], (u + 5, v - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return out
