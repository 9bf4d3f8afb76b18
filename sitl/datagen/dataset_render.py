"""One car block's scene and its labelled samples, shared by the views and the sequences.

A car block is one car in one randomised scene (its yaw, the lighting, clutter on the ground in
some): :func:`open_block` builds it, :func:`render_sample` renders one camera pose of it with its
instance labels and keypoints and writes the image, the label PNG and the sample's JSON line
(docs/dataset-format.md). The independent views (``sitl.datagen.dataset``) and the image sequences
(``sitl.datagen.dataset_sequences``) differ only in the camera poses they ask for.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from config import SimConfig
from control.geometry import PinholeCamera, Pose

from sitl.cars.car import CarModel
from sitl.datagen.dataset_cars import CarChoice
from sitl.datagen.dataset_io import DatasetWriter
from sitl.render.render import SceneRenderer, project_keypoints
from sitl.render.scene import Lighting, Scene, build_scene, random_lighting
from sitl.datagen.viewpoints import CarExtent

CLUTTER_FRACTION = 0.3  # of car blocks (scenes) with clutter on the ground
CLUTTER_MARGIN_M = 1.5  # clutter stands this much beyond the farthest view from the car


@dataclass(frozen=True)
class SceneSetup:
    """The randomised scene of one car block (recorded in every sample's line)."""

    car_yaw_rad: float
    lighting: Lighting
    clutter: bool

    def describe(self) -> dict:
        return {"car_yaw_deg": round(math.degrees(self.car_yaw_rad), 4), "clutter": self.clutter,
                "lighting": {k: round(v, 5) for k, v in dataclasses.asdict(self.lighting).items()}}


def random_setup(rng: np.random.Generator) -> SceneSetup:
    return SceneSetup(float(rng.uniform(-math.pi, math.pi)), random_lighting(rng),
                      bool(rng.random() < CLUTTER_FRACTION))


@dataclass(frozen=True, eq=False)
class BlockScene:
    """One car block's world: the car, its box, the randomised setup, the MuJoCo scene and its data."""

    choice: CarChoice
    block: int
    car: CarModel
    extent: CarExtent
    setup: SceneSetup
    scene: Scene
    data: object  # the scene's mujoco.MjData

    def car_info(self) -> dict:
        c = self.choice
        return {"name": c.name, "file": c.file, "style": c.spec.style, "block": self.block}


def open_block(choice: CarChoice, block: int, car: CarModel, extent: CarExtent, setup: SceneSetup,
               rng: np.random.Generator, camera: PinholeCamera, sim_cfg: SimConfig, keepout_m: float,
               writer: DatasetWriter) -> BlockScene:
    """Build the block's scene (clutter beyond ``keepout_m`` from the hull) and write its car's spec."""
    scene = build_scene(car, (0.0, 0.0, setup.car_yaw_rad), sim_cfg.world, camera, rng, clutter=setup.clutter,
                        lighting=setup.lighting, clutter_keepout_m=keepout_m)
    writer.add_car(choice)
    return BlockScene(choice, block, car, extent, setup, scene, scene.make_data())


def render_sample(bs: BlockScene, renderer: SceneRenderer, T_car_cam: Pose, index: int, view_info: dict,
                  writer: DatasetWriter, timings: dict, lead: dict | None = None) -> None:
    """Render, label and write one view of the block; ``lead`` keys go first in its line."""
    t1 = time.perf_counter()
    T_world_cam = bs.scene.T_world_car @ T_car_cam
    frame = renderer.render(bs.data, T_world_cam)  # depth comes with the labels' pass
    uv, visible = project_keypoints(bs.scene, T_world_cam, renderer.camera, depth=frame.depth)
    t2 = time.perf_counter()
    record = {**(lead or {}), "car": bs.car_info(), "scene": bs.setup.describe(), "view": view_info,
              "T_world_cam": _matrix(T_world_cam), "T_world_car": _matrix(bs.scene.T_world_car),
              **label_summary(frame.labels, uv, visible, bs.car.category)}
    writer.add_sample(index, frame.rgb, frame.labels, record)
    timings["render_s"] += t2 - t1
    timings["write_s"] += time.perf_counter() - t2



def label_summary(labels: np.ndarray, uv: np.ndarray, visible: np.ndarray, category) -> dict:
    """Keypoints (uv, visibility), the car's pixel box and the pixel count of each visible instance."""
    counts = np.bincount(labels.ravel(), minlength=len(category.instances))
    ys, xs = np.nonzero(labels)
    bbox = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1] if len(xs) else None
    return {
        "keypoints": {"uv_px": [[round(float(c), 3) for c in p] if np.isfinite(p).all() else None for p in uv],
                      "visible": [bool(v) for v in visible]},
        "bbox_px": bbox,
        "visible_parts": {category.instances[i].name: int(counts[i]) for i in np.flatnonzero(counts[1:]) + 1},
    }


def _matrix(T: Pose) -> list[list[float]]:
    return [[round(float(x), 7) for x in row] for row in T.as_matrix()]
