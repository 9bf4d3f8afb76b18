"""``mavinspect dataset synth``: the synthetic training set, with exact labels.

Renders many procedural cars (new random shape, colours, lighting and ground
every ``views_per_car`` images; clutter in some scenes) from the paper's
viewpoint grid plus oblique and close-up views (sec. 7.1.2, ``sitl.viewpoints``),
and writes RGB images, instance-label PNGs and one JSON line per image. The
format is documented in ``docs/dataset-format.md``; :func:`read_samples` and
:func:`read_info` read it back.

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
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from config import SimConfig, load_sim_config  # noqa: E402
from control.geometry import PinholeCamera, Pose  # noqa: E402

from .car import (TEMPLATE_CAR, CarSpec, build_car, evaluation_car_names, load_car,  # noqa: E402
                  random_car, shipped_car_names)
from .render import SceneRenderer, project_keypoints  # noqa: E402
from .scene import Lighting, build_scene, random_lighting  # noqa: E402
from .viewpoints import (CarExtent, RandomViewRanges, ViewGrid, ViewRequest, ViewSampler,  # noqa: E402
                         plan_views, view_proportions)

FORMAT_VERSION = 1
MAX_COUNT = 999_999  # six-digit file names
# A new car (MuJoCo model and renderer) every this many images: a new renderer costs ~0.15-0.3 s here
# (its GL context), as much as ~10 renders at 320x240; see docs/dataset-format.md for the measurements.
VIEWS_PER_CAR = 16
TEMPLATE_EVERY = 10  # by default, every 10th car block is the template car (``--exclude template``)
CLUTTER_FRACTION = 0.3  # of car blocks (scenes) with clutter on the ground
CLUTTER_MARGIN_M = 1.5  # clutter stands this much beyond the farthest view from the car
JPEG_QUALITY = 95
SIZE_RANGE_PX = (16, 4096)
STREAM_PLAN, STREAM_CAR, STREAM_VIEW = 0, 1, 2
# PyOpenGL logs "No OpenGL_accelerate module loaded" at INFO when the renderer starts; it is not news.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)


# --- which cars ----------------------------------------------------------------------------


@dataclass(frozen=True)
class CarChoice:
    """One car block's car: its name (``random_NNNNN`` for generated ones) and its spec."""

    name: str
    spec: CarSpec
    file: str  # where the spec is written, relative to the dataset folder


class CarPool:
    """The cars of a set: the given ones (cycled block by block), or random cars.

    By default each block gets a new car from ``random_car`` (the generator's
    whole distribution) and every ``TEMPLATE_EVERY``-th block the template car;
    the named evaluation cars are only used when ``cars`` names them.
    """

    def __init__(self, cars: list[str] | None = None, exclude: tuple[str, ...] | list[str] = ()):
        excluded = {_car_key(c) for c in exclude}
        for c in exclude:  # an unknown name in --exclude is as wrong as in --cars
            load_car(c)
        self.given: list[tuple[str, CarSpec]] | None = None
        if cars:
            keep = [c for c in dict.fromkeys(cars) if _car_key(c) not in excluded]
            if not keep:
                raise ValueError(f"--exclude {' '.join(exclude)} leaves none of --cars {' '.join(cars)}")
            self.given = [(_car_key(c), load_car(c)) for c in keep]
            names = [n for n, _ in self.given]
            if len(set(names)) < len(names):
                raise ValueError(f"--cars: two cars share a name ({', '.join(names)}); rename a YAML file")
        self.use_template = TEMPLATE_CAR not in excluded and TEMPLATE_CAR in shipped_car_names()
        self.template = load_car(TEMPLATE_CAR) if self.use_template else None

    def describe(self) -> dict:
        if self.given is not None:
            return {"mode": "given", "names": [n for n, _ in self.given]}
        return {"mode": "random", "template_every": TEMPLATE_EVERY if self.use_template else None,
                "never_used": evaluation_car_names()}

    def choose(self, block: int, rng: np.random.Generator) -> CarChoice:
        if self.given is not None:
            name, spec = self.given[block % len(self.given)]
            return CarChoice(name, spec, f"cars/{name}.yaml")
        if self.use_template and block % TEMPLATE_EVERY == TEMPLATE_EVERY - 1:
            return CarChoice(TEMPLATE_CAR, self.template, f"cars/{TEMPLATE_CAR}.yaml")
        name = f"random_{block:05d}"
        return CarChoice(name, random_car(rng), f"cars/{name}.yaml")


def _car_key(name_or_path: str) -> str:
    """The name a car goes by in the set: a shipped name, or a YAML file's stem."""
    return Path(str(name_or_path)).stem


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
               views_per_car: int = VIEWS_PER_CAR, command: str | None = None) -> dict:
    """Render ``count`` labelled images into ``out_dir``; returns counts, timings and the rate.

    ``size`` is (width_px, height_px) (default: the camera config's).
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
    plan = plan_views(count, np.random.default_rng([seed, STREAM_PLAN]), ViewGrid(), use_grid=grid)
    command = command or equivalent_command(count, seed, cars, exclude, size, grid)
    writer = DatasetWriter(Path(out_dir), info_header(camera, sim_cfg, count, seed, command, grid, pool,
                                                      views_per_car))
    bar = Progress(count, enabled=progress)
    timings = {"build_s": 0.0, "render_s": 0.0, "write_s": 0.0}
    t0 = time.perf_counter()
    try:
        for block, start in enumerate(range(0, count, views_per_car)):
            rng = np.random.default_rng([seed, STREAM_CAR, block])
            choice = pool.choose(block, rng)
            for _ in render_block(choice, block, start, plan[start:start + views_per_car], rng, camera,
                                  sim_cfg, seed, writer, timings):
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
                grid: bool, pool: CarPool, views_per_car: int) -> dict:
    """``dataset.json`` (before ``complete`` and ``written`` are filled in)."""
    from config.category import car_category

    cat = car_category()
    g = ViewGrid()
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
                     "instance_to_class": cat.instance_to_class_lut().tolist()},
        "image": {"width_px": camera.width_px, "height_px": camera.height_px, "rgb": "images/{index:06d}.jpg",
                  "labels": "labels/{index:06d}.png", "jpeg_quality": JPEG_QUALITY},
        "camera": {"K": camera.K.tolist(), "distortion": camera.distortion.tolist(),
                   "tilt_deg": sim_cfg.camera.tilt_deg, "mount": sim_cfg.camera.mount},
        "views": {"grid": grid, "yaw_count": g.yaw_count, "heights_m": list(g.heights_m),
                  "distances_half_lengths": list(g.distances_half_lengths),
                  "proportions": view_proportions(grid), "ranges": dataclasses.asdict(RandomViewRanges())},
        "cars": {**pool.describe(), "views_per_car": views_per_car, "clutter_fraction": CLUTTER_FRACTION},
    }


def equivalent_command(count, seed, cars, exclude, size, grid) -> str:
    """The ``mavinspect dataset synth`` line that rewrites this set (into any ``--out``)."""
    parts = ["mavinspect", "dataset", "synth", "--count", str(count), "--seed", str(seed)]
    if cars:
        parts += ["--cars", *map(str, cars)]
    if exclude:
        parts += ["--exclude", *map(str, exclude)]
    if size:
        parts += ["--width", str(size[0]), "--height", str(size[1])]
    if not grid:
        parts.append("--no-grid")
    return " ".join(parts)


# --- rendering and writing ----------------------------------------------------------------


class DatasetWriter:
    """The output folder: ``dataset.json`` first (``complete: false``), then images and lines.

    Each sample's image and label files are written before its JSON line, and
    the line is flushed at once, so whatever a crash leaves is a valid prefix.
    """

    def __init__(self, out_dir: Path, info: dict):
        if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
            raise ValueError(f"--out {out_dir}: exists and is not an empty folder; choose a new one")
        (out_dir / "images").mkdir(parents=True, exist_ok=True)
        (out_dir / "labels").mkdir(exist_ok=True)
        (out_dir / "cars").mkdir(exist_ok=True)
        self.out_dir, self.info = out_dir, info
        self.written, self._cars = 0, set()
        self._write_info()
        self._lines = open(out_dir / "samples.jsonl", "w", encoding="utf-8")

    @property
    def car_count(self) -> int:
        return len(self._cars)

    def add_car(self, choice: CarChoice) -> None:
        if choice.file in self._cars:
            return
        path = self.out_dir / choice.file
        path.write_text(yaml.safe_dump(_plain(dataclasses.asdict(choice.spec)), sort_keys=False))
        self._cars.add(choice.file)

    def add_sample(self, index: int, rgb: np.ndarray, labels: np.ndarray, record: dict) -> None:
        name = f"{index:06d}"
        _imwrite(self.out_dir / "images" / f"{name}.jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        _imwrite(self.out_dir / "labels" / f"{name}.png", labels, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        line = {"index": index, "image": f"images/{name}.jpg", "labels": f"labels/{name}.png", **record}
        self._lines.write(json.dumps(line, separators=(",", ":")) + "\n")
        self._lines.flush()
        self.written += 1

    def finish(self) -> None:
        self._lines.close()
        self.info["complete"] = self.written == self.info["count"]
        self._write_info()

    def close_incomplete(self) -> None:
        """After a failure: the lines so far stay valid; ``dataset.json`` says how many."""
        self._lines.close()
        self._write_info()

    def _write_info(self) -> None:
        self.info["written"] = self.written
        tmp = self.out_dir / "dataset.json.tmp"
        tmp.write_text(json.dumps(self.info, indent=1) + "\n")
        os.replace(tmp, self.out_dir / "dataset.json")


def _imwrite(path: Path, image: np.ndarray, params: list[int]) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(image), params):
        raise OSError(f"cannot write {path}")


def _plain(value):
    """Tuples to lists, numpy scalars to floats: YAML that ``load_car`` reads back."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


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


def render_block(choice: CarChoice, block: int, start: int, requests: list[ViewRequest],
                 rng: np.random.Generator, camera: PinholeCamera, sim_cfg: SimConfig, seed: int,
                 writer: DatasetWriter, timings: dict):
    """Build one car's scene, then render, label and write its views (yields each index written)."""
    t0 = time.perf_counter()
    car = build_car(choice.spec)
    setup = random_setup(rng)
    extent = CarExtent.of(car)
    ranges = RandomViewRanges()
    keepout_m = ranges.oblique_distance_half_lengths[1] * extent.half_length_m + CLUTTER_MARGIN_M
    scene = build_scene(car, (0.0, 0.0, setup.car_yaw_rad), sim_cfg.world, camera, rng, clutter=setup.clutter,
                        lighting=setup.lighting, clutter_keepout_m=keepout_m)
    data = scene.make_data()
    sampler = ViewSampler(extent, math.radians(sim_cfg.camera.tilt_deg), camera.hfov_rad, camera.vfov_rad,
                          ranges=ranges)
    writer.add_car(choice)
    car_info = {"name": choice.name, "file": choice.file, "style": choice.spec.style, "block": block}
    scene_info = setup.describe()
    renderer = SceneRenderer(scene, camera)
    timings["build_s"] += time.perf_counter() - t0
    with renderer:
        for k, request in enumerate(requests):
            index = start + k
            view = sampler.sample(request, np.random.default_rng([seed, STREAM_VIEW, index]))
            t1 = time.perf_counter()
            T_world_cam = scene.T_world_car @ view.T_car_cam
            frame = renderer.render(data, T_world_cam)  # depth comes with the labels' pass
            uv, visible = project_keypoints(scene, T_world_cam, camera, depth=frame.depth)
            t2 = time.perf_counter()
            record = {"car": car_info, "scene": scene_info, "view": view.describe(sampler.grid, extent),
                      "T_world_cam": _matrix(T_world_cam), "T_world_car": _matrix(scene.T_world_car),
                      **label_summary(frame.labels, uv, visible, car.category)}
            writer.add_sample(index, frame.rgb, frame.labels, record)
            timings["render_s"] += t2 - t1
            timings["write_s"] += time.perf_counter() - t2
            yield index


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


# --- reading a set back --------------------------------------------------------------------


def read_info(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / "dataset.json").read_text())


def read_samples(out_dir: str | Path) -> list[dict]:
    """The samples of a set, in order; a last line cut short by a crash is ignored."""
    text = (Path(out_dir) / "samples.jsonl").read_text()
    lines = text.split("\n")
    return [json.loads(line) for line in lines[:-1] if line]  # the part after the last newline is unfinished


# --- progress ------------------------------------------------------------------------------


class Progress:
    """A small progress bar on stderr: redrawn in place on a terminal, every 10 % otherwise."""

    def __init__(self, total: int, enabled: bool = True, stream=None, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done, self.t0, self._last_draw, self._last_decile = 0, time.perf_counter(), 0.0, -1

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        decile = 10 * self.done // self.total
        if self.tty and (now - self._last_draw > 0.1 or self.done == self.total):
            self.stream.write("\r" + self.line(now))
            self._last_draw = now
        elif not self.tty and decile != self._last_decile:
            self.stream.write(self.line(now) + "\n")
            self._last_decile = decile
        self.stream.flush()

    def line(self, now: float) -> str:
        frac = self.done / self.total
        filled = int(self.width * frac)
        elapsed = now - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        eta_s = f"{eta:.0f}s" if math.isfinite(eta) else "?"
        return (f"synth {100 * frac:3.0f}% |{'#' * filled}{' ' * (self.width - filled)}| "
                f"{self.done}/{self.total} {rate:.1f} img/s eta {eta_s}")

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


# --- command line --------------------------------------------------------------------------


def synth_main(args) -> int:
    """``mavinspect dataset synth`` (options as in ``app/cli.py``)."""
    sim_cfg = load_sim_config(getattr(args, "config", None))
    size = resolve_size(sim_cfg.camera.width_px, sim_cfg.camera.height_px, args.width, args.height)
    cars, exclude = args.cars or None, tuple(args.exclude or ())
    command = equivalent_command(args.count, args.seed, cars, exclude, size, not args.no_grid)
    if getattr(args, "config", None):
        command += f" --config {args.config}"
    result = synthesize(args.out, args.count, args.seed, cars=cars, exclude=exclude, size=size,
                        grid=not args.no_grid, sim_cfg=sim_cfg, progress=True, command=command)
    print(json.dumps(result))
    return 0


__all__ = ["CarPool", "FORMAT_VERSION", "MAX_COUNT", "Progress", "VIEWS_PER_CAR", "dataset_camera",
           "read_info", "read_samples", "synth_main", "synthesize"]
