"""Write ``config/templates/car_template.yaml``: the template car as pose induction needs it.

    python -m sitl.cars.export_template [--out PATH] [--images DIR]
    python -m sitl.cars.export_template --styles     # the template library: config/templates/<style>.yaml

The library's members are the mid-range car of each training style (sitl/cars/car_random.py
``style_mid_car``); the mission's ``induction.templates`` chooses which it fits (mission/plan.py).

The template car (``config/cars/template.yaml``) stands at the world origin
facing north, so the world NED frame is the car frame. For each side a camera
hovers ``VANTAGE_DISTANCE_M`` out from the side's face, ``VANTAGE_HEIGHT_M``
above the ground, yawed toward the side's centre, tilted ``TEMPLATE_TILT_DEG``
(the template's own camera, 10 deg, whatever the drone's: the views define where
each side's vantage is; the oracle flies 96/96 with the 20 deg drone camera on
them); the car is rendered from there and the pixels of the keypoints inside the
image, with their visibility (depth tested, as the training data), are the
side's desired view (the paper's desired image ``I*_s`` as annotations, sec. 5).
Hidden keypoints are kept, flagged: a side view sees only ~3 of them, too few
for PnP, and a keypoint CNN predicts hidden ones too, with low confidence. The pose is stored as well, for tests
only: ``control.pose_induction.template_vantage_poses`` recovers it by PnP.
``--images`` also saves the desired images as PNG for people to look at.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from config import CONFIG_DIR, load_sim_config, replace_from_dict  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z  # noqa: E402

from sitl.cars.car import TEMPLATE_CAR, build_car, load_car  # noqa: E402
from sitl.render.render import SceneRenderer, project_keypoints  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402

OUT_PATH = CONFIG_DIR / "templates" / "car_template.yaml"
VANTAGE_DISTANCE_M = 4.0  # camera centre to the side's face, horizontally
VANTAGE_HEIGHT_M = 1.4  # camera centre above the ground
TEMPLATE_TILT_DEG = 10.0  # the template views' camera tilt (the simulator's default until it became 20)
DECIMALS = 6


def vantage_pose(car, side: str, tilt_rad: float, distance_m: float = VANTAGE_DISTANCE_M,
                 height_m: float = VANTAGE_HEIGHT_M) -> Pose:
    """``T_car_cam`` of the camera looking at ``side`` of ``car`` (a CarModel), see the module docstring."""
    half_l, half_w = car.spec.length_m / 2, car.spec.width_m / 2
    outward, centre = {"front": ((1, 0), (half_l, 0)), "back": ((-1, 0), (-half_l, 0)),
                       "left": ((0, -1), (0, -half_w)), "right": ((0, 1), (0, half_w))}[side]
    n, e = np.add(centre, np.multiply(outward, distance_m))
    yaw = float(np.arctan2(-outward[1], -outward[0]))
    return T_world_cam(Pose(rot_z(yaw), (n, e, -height_m)), tilt_rad)


def template_document(images_dir: Path | None = None, spec=None, source: str | None = None) -> dict:
    """The YAML document (a dict) of the template model, rendered now: of the template car, or of ``spec``
    (a CarSpec, described by ``source``)."""
    cfg = replace_from_dict(load_sim_config(), {"camera": {"tilt_deg": TEMPLATE_TILT_DEG}})
    cam_cfg = cfg.camera
    camera = PinholeCamera.from_intrinsics(cam_cfg.fx_px, cam_cfg.fy_px, cam_cfg.cx_px, cam_cfg.cy_px,
                                           cam_cfg.width_px, cam_cfg.height_px)
    car = build_car(load_car(TEMPLATE_CAR) if spec is None else spec)
    scene = build_scene(car, (0.0, 0.0, 0.0), cfg.world, camera)
    names = car.category.keypoint_names
    views = {}
    with SceneRenderer(scene) as renderer:
        data = scene.make_data()
        for side in ("front", "left", "right", "back"):
            T = vantage_pose(car, side, np.radians(cam_cfg.tilt_deg))
            frame = renderer.render(data, T, what=("rgb", "depth") if images_dir else ("depth",))
            uv, visible = project_keypoints(scene, T, depth=frame.depth)
            in_image = camera.in_image(np.nan_to_num(uv, nan=-1e9))
            views[side] = {
                "keypoints_px": {n: _r(uv[i]) for i, n in enumerate(names) if in_image[i]},
                "visible": [n for i, n in enumerate(names) if visible[i]],
                "vantage_R_template_cam": [_r(row) for row in T.R],
                "vantage_t_template_cam_m": _r(T.t),
            }
            if images_dir is not None:
                _save_image(images_dir / f"desired_{side}.png", frame.rgb, uv, visible)
    return {
        "source": f"config/cars/{TEMPLATE_CAR}.yaml" if source is None else source,
        "camera": {"width_px": camera.width_px, "height_px": camera.height_px, "fx_px": camera.fx,
                   "fy_px": camera.fy, "cx_px": camera.cx, "cy_px": camera.cy,
                   "tilt_deg": float(cam_cfg.tilt_deg)},
        "keypoints_m": {n: _r(car.keypoints_car_m[n]) for n in names},
        "hull_points_m": [_r(p) for p in car.hull_points_car_m],
        "views": views,
    }


def _r(v) -> list[float]:
    return [round(float(x), DECIMALS) + 0.0 for x in np.ravel(v)]


def _save_image(path: Path, rgb: np.ndarray, uv: np.ndarray, visible: np.ndarray) -> None:
    import cv2

    img = np.ascontiguousarray(rgb[..., ::-1])
    for (u, v), vis in zip(uv, visible):
        if vis:
            cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 255, 0), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


HEADER = ("# The template car for pose induction (sec. 5): keypoints and hull in its frame (x to the\n"
          "# headlights, y right, z down, origin on the ground under the centre), metres; per side the\n"
          "# desired view as keypoint pixels. Generated by `python -m sitl.cars.export_template`; do not edit.\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT_PATH)
    ap.add_argument("--images", type=Path, default=None, help="also write the desired images here")
    ap.add_argument("--styles", action="store_true",
                    help="write the library instead: config/templates/<style>.yaml, one per training style")
    args = ap.parse_args(argv)
    if args.styles:
        from sitl.cars.car_random import TRAINING_RANGES, style_mid_car

        jobs = [(OUT_PATH.parent / f"{style}.yaml", style_mid_car(style), f"sitl.cars.car_random.style_mid_car('{style}')",
                 None if args.images is None else args.images / style) for style in TRAINING_RANGES]
    else:
        jobs = [(args.out, None, None, args.images)]
    for out, spec, source, images in jobs:
        doc = template_document(images, spec, source)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(HEADER + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100))
        counts = ", ".join(f"{s}: {len(v['visible'])}/{len(v['keypoints_px'])}" for s, v in doc["views"].items())
        print(f"wrote {out} (visible/in-image keypoints per side: {counts})")


if __name__ == "__main__":
    main()
