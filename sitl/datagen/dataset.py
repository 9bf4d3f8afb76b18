"""``mavinspect dataset synth``: the synthetic training set, with exact labels.

Renders many procedural cars (new random shape, colours, lighting and ground
every ``views_per_car`` images; clutter in some scenes) from the paper's
viewpoint grid plus oblique and close-up views (sec. 7.1.2, ``sitl.datagen.viewpoints``),
and writes RGB images, instance-label PNGs and one JSON line per image. The
format is documented in ``docs/dataset-format.md``; :func:`read_samples` and
:func:`read_info` (``sitl.datagen.dataset_io``) read it back. Image sequences
(``--sequences``) are ``sitl.datagen.dataset_sequences``; they share the car pool
(``sitl.datagen.dataset_cars``), the scene building (:func:`open_block`) and the
per-sample rendering (:func:`render_sample`, both ``sitl.datagen.dataset_render``).

Deterministic for a seed: every car block and every view draws from its own
stream ``np.random.default_rng([seed, stream, index])``, so the same command
writes byte-identical files. The 12 named evaluation cars are never used unless
``cars`` names them.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import dataclasses  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from config import SimConfig, load_sim_config  # noqa: E402
from control.geometry import PinholeCamera  # noqa: E402

from sitl.cars.car import build_car  # noqa: E402
from sitl.datagen.dataset_cars import CarChoice, CarPool  # noqa: E402
from sitl.datagen.dataset_closeups import CloseupOptions  # noqa: E402
from sitl.datagen.dataset_io import JPEG_QUALITY, DatasetWriter, Progress, read_info, read_samples  # noqa: E402
from sitl.datagen.dataset_render import (CLUTTER_FRACTION, CLUTTER_MARGIN_M, BlockScene, open_block,  # noqa: E402
                                         random_setup, render_sample)
from sitl.render.render import SceneRenderer  # noqa: E402
from sitl.datagen.viewpoints import (CarExtent, RandomViewRanges, ViewGrid, ViewRequest, ViewSampler,  # noqa: E402
                                     plan_views, view_proportions)

FORMAT_VERSION = 1
MAX_COUNT = 999_999  # six-digit file names
DEFAULT_COUNT = 1000  # --count
# A new car (MuJoCo model and renderer) every this many images: a new renderer costs ~0.15-0.3 s here
# (its GL context), as much as ~10 renders at 320x240; see docs/dataset-format.md for the measurements.
VIEWS_PER_CAR = 16
SIZE_RANGE_PX = (16, 4096)
STREAM_PLAN, STREAM_CAR, STREAM_VIEW = 0, 1, 2
# PyOpenGL logs "No OpenGL_accelerate module loaded" at INFO when the renderer starts; it is not news.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)


# --- camera --------------------------------------------------------------------------------


def dataset_camera(sim_cfg: SimConfig, size: tuple[int, int] | None) -> PinholeCamera:
    """The configured camera, its intrinsics rescaled to ``size = (width_px, height_px)``.

    Scaling keeps the field of view: ``fx' = fx * W'/W`` and, with pixel
    centres at integers, ``cx' = (cx + 0.5) * W'/W - 0.5`` (likewise y).
    """
    cam = PinholeCamera.from_config(sim_cfg.camera)
    if size is None:
        return cam
    w, h = size
    for option, v in (("--width", w), ("--height", h)):
        if not (isinstance(v, int) and SIZE_RANGE_PX[0] <= v <= SIZE_RANGE_PX[1]):
            raise ValueError(f"{option} must be an integer in {SIZE_RANGE_PX[0]}..{SIZE_RANGE_PX[1]}, got {v!r}")
    sx, sy = w / cam.width_px, h / cam.height_px
    return PinholeCamera.from_intrinsics(cam.fx * sx, cam.fy * sy, (cam.cx + 0.5) * sx - 0.5,
                                         (cam.cy + 0.5) * sy - 0.5, w, h, cam.distortion)


def resolve_size(cfg_w: int, cfg_h: int, width: int | None, height: int | None) -> tuple[int, int] | None:
    """``--width``/``--height``: either or both; a lone one keeps the configured aspect ratio."""
    if width is None and height is None:
        return None
    if height is None:
        height = max(1, round(width * cfg_h / cfg_w))
    if width is None:
        width = max(1, round(height * cfg_w / cfg_h))
    return int(width), int(height)


# --- the set -------------------------------------------------------------------------------


def synthesize(out_dir: str | Path, count: int, seed: int, cars: list[str] | None = None,
               exclude: tuple[str, ...] | list[str] = (), size: tuple[int, int] | None = None,
               grid: bool = True, sim_cfg: SimConfig | None = None, progress: bool = True,
               views_per_car: int = VIEWS_PER_CAR, command: str | None = None,
               closeups: CloseupOptions = CloseupOptions()) -> dict:
    """Render ``count`` labelled images into ``out_dir``; returns counts, timings and the rate.

    ``size`` is (width_px, height_px) (default: the camera config's);
    ``closeups`` the part-focused options (``sitl.datagen.dataset_closeups``).
    ``command`` is recorded in ``dataset.json`` (default: the equivalent
    ``mavinspect dataset synth`` line without ``--out``).
    """
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_COUNT:
        raise ValueError(f"--count must be an integer in 1..{MAX_COUNT}, got {count!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed!r}")
    if not isinstance(views_per_car, int) or views_per_car < 1:
        raise ValueError(f"views_per_car must be a positive integer, got {views_per_car!r}")
    sim_cfg = load_sim_config() if sim_cfg is None else sim_cfg
    camera = dataset_camera(sim_cfg, size)
    pool = CarPool(cars, exclude)
    plan = plan_views(count, np.random.default_rng([seed, STREAM_PLAN]), ViewGrid(), use_grid=grid,
                      closeup_fraction=closeups.fraction)
    command = command or equivalent_command(count, seed, cars, exclude, size, grid, closeups)
    writer = DatasetWriter(Path(out_dir), info_header(camera, sim_cfg, count, seed, command, grid, pool,
                                                      views_per_car, closeups))
    timings = {"build_s": 0.0, "render_s": 0.0, "write_s": 0.0}

    def blocks():
        for block, start in enumerate(range(0, count, views_per_car)):
            rng = np.random.default_rng([seed, STREAM_CAR, block])
            choice = pool.choose(block, rng)
            yield render_block(choice, block, start, plan[start:start + views_per_car], rng, camera,
                               sim_cfg, seed, writer, timings, closeups.ranges())

    return write_blocks(writer, blocks(), timings, progress)


def write_blocks(writer: DatasetWriter, blocks, timings: dict, progress: bool) -> dict:
    """Run every block (each a generator yielding the indices it wrote) with a progress bar, then finish.

    A failure leaves the lines written so far and ``dataset.json`` saying how
    many (``complete: false``). Returns counts, seconds, the rate and ``timings``.
    """
    out_dir = writer.out_dir
    bar = Progress(writer.info["count"], enabled=progress)
    t0 = time.perf_counter()
    try:
        for block in blocks:
            for _ in block:
                bar.update(1)
    except BaseException:
        writer.close_incomplete()
        raise
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    writer.finish()
    rate = writer.written / elapsed if elapsed > 0 else float("inf")
    result = {"out": str(out_dir), "images": writer.written, "cars": writer.car_count, "seconds": round(elapsed, 3),
              "images_per_s": round(rate, 2), **{k: round(v, 3) for k, v in timings.items()}}
    if progress:
        cars_word = "car" if writer.car_count == 1 else "cars"
        print(f"wrote {writer.written} images of {writer.car_count} {cars_word} to {out_dir} in {elapsed:.1f} s "
              f"({rate:.1f} images/s)", file=sys.stderr)
    return result


def info_header(camera: PinholeCamera, sim_cfg: SimConfig, count: int, seed: int, command: str,
                grid: bool, pool: CarPool, views_per_car: int,
                closeups: CloseupOptions = CloseupOptions()) -> dict:
    """``dataset.json`` (before ``complete`` and ``written`` are filled in); default options add no keys."""
    from config.category import car_category

    cat = car_category()
    closeups.check(cat.keypoint_names)  # before the folder is made
    g = ViewGrid()
    ranges = dataclasses.asdict(closeups.ranges())
    if ranges["closeup_keypoints"] is None:  # every keypoint: the same dataset.json as before the option
        del ranges["closeup_keypoints"]
    return {
        "format_version": FORMAT_VERSION,
        "complete": False,
        "count": count,
        "written": 0,
        "seed": seed,
        "command": command,
        "category": {"name": "car", "file": "config/categories/car.yaml", "classes": list(cat.classes),
                     "instances": [dataclasses.asdict(i) for i in cat.instances],
                     "keypoints": [dataclasses.asdict(k) for k in cat.keypoints],
                     "instance_to_class": cat.instance_to_class_lut().tolist(),
                     "faces": {k: list(v) for k, v in cat.faces.items()}, "small_parts": list(cat.small_parts)},
        "image": {"width_px": camera.width_px, "height_px": camera.height_px, "rgb": "images/{index:06d}.jpg",
                  "labels": "labels/{index:06d}.png", "jpeg_quality": JPEG_QUALITY},
        "camera": {"K": camera.K.tolist(), "distortion": camera.distortion.tolist(),
                   "tilt_deg": sim_cfg.camera.tilt_deg, "mount": sim_cfg.camera.mount},
        "views": {"grid": grid, "yaw_count": g.yaw_count, "heights_m": list(g.heights_m),
                  "distances_half_lengths": list(g.distances_half_lengths),
                  "proportions": view_proportions(grid, closeups.fraction), "ranges": ranges},
        "cars": {**pool.describe(), "views_per_car": views_per_car, "clutter_fraction": CLUTTER_FRACTION},
    }


def car_and_size_options(cars, exclude, size) -> list[str]:
    """``--cars``, ``--exclude``, ``--width``/``--height`` as given (the equivalent commands' shared part)."""
    parts = []
    if cars:
        parts += ["--cars", *map(str, cars)]
    if exclude:
        parts += ["--exclude", *map(str, exclude)]
    if size:
        parts += ["--width", str(size[0]), "--height", str(size[1])]
    return parts


def equivalent_command(count, seed, cars, exclude, size, grid, closeups=CloseupOptions()) -> str:
    """The ``mavinspect dataset synth`` line that rewrites this set (into any ``--out``)."""
    parts = ["mavinspect", "dataset", "synth", "--count", str(count), "--seed", str(seed),
             *car_and_size_options(cars, exclude, size)]
    if not grid:
        parts.append("--no-grid")
    parts += closeups.options()
    return " ".join(parts)


# --- one car block's views -----------------------------------------------------------------


def render_block(choice: CarChoice, block: int, start: int, requests: list[ViewRequest],
                 rng: np.random.Generator, camera: PinholeCamera, sim_cfg: SimConfig, seed: int,
                 writer: DatasetWriter, timings: dict, ranges: RandomViewRanges = RandomViewRanges()):
    """Build one car's scene, then render, label and write its views (yields each index written)."""
    t0 = time.perf_counter()
    car = build_car(choice.spec)
    setup = random_setup(rng)
    extent = CarExtent.of(car)
    keepout_m = ranges.oblique_distance_half_lengths[1] * extent.half_length_m + CLUTTER_MARGIN_M
    bs = open_block(choice, block, car, extent, setup, rng, camera, sim_cfg, keepout_m, writer)
    sampler = ViewSampler(extent, math.radians(sim_cfg.camera.tilt_deg), camera.hfov_rad, camera.vfov_rad,
                          ranges=ranges)
    renderer = SceneRenderer(bs.scene, camera)
    timings["build_s"] += time.perf_counter() - t0
    with renderer:
        for k, request in enumerate(requests):
            index = start + k
            view = sampler.sample(request, np.random.default_rng([seed, STREAM_VIEW, index]))
            render_sample(bs, renderer, view.T_car_cam, index, view.describe(sampler.grid, extent), writer, timings)
            yield index


# --- command line --------------------------------------------------------------------------


def synth_main(args) -> int:
    """``mavinspect dataset synth`` (options as in ``app/cli/cli.py``); ``--sequences`` writes image sequences."""
    sim_cfg = load_sim_config(getattr(args, "config", None))
    size = resolve_size(sim_cfg.camera.width_px, sim_cfg.camera.height_px, args.width, args.height)
    cars, exclude = args.cars or None, tuple(args.exclude or ())
    closeups = CloseupOptions.from_args(args)
    if getattr(args, "sequences", None) is not None:
        if closeups != CloseupOptions():
            raise ValueError(f"{' '.join(closeups.options()[:1])}: close-up options are for independent views, "
                             "not --sequences")
        from sitl.datagen.dataset_sequences import sequences_main

        return sequences_main(args, sim_cfg, size, cars, exclude)
    for option in ("frames", "frame_period_s"):
        if getattr(args, option, None) is not None:
            raise ValueError(f"--{option.replace('_', '-')} needs --sequences")
    count = DEFAULT_COUNT if args.count is None else args.count
    command = equivalent_command(count, args.seed, cars, exclude, size, not args.no_grid, closeups)
    if getattr(args, "config", None):
        command += f" --config {args.config}"
    result = synthesize(args.out, count, args.seed, cars=cars, exclude=exclude, size=size, grid=not args.no_grid,
                        sim_cfg=sim_cfg, progress=True, command=command, closeups=closeups)
    print(json.dumps(result))
    return 0


__all__ = ["BlockScene", "CarPool", "DEFAULT_COUNT", "FORMAT_VERSION", "MAX_COUNT", "Progress", "VIEWS_PER_CAR",
           "car_and_size_options", "dataset_camera", "open_block", "read_info", "read_samples", "render_sample", "synth_main", "synthesize",
           "write_blocks"]
