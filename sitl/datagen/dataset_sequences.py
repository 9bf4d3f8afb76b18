"""``mavinspect dataset synth --sequences N --frames F``: image sequences for multiview fusion.

Issue 4: "Fusion measurably helps: ``mavinspect eval-perception`` on held-out
image sequences reports mean IoU with and without fusion." Each sequence is one
car in one scene, seen in ``F`` consecutive frames (at the camera rate, 30 Hz, or
``--frame-period-s``) by a camera moving like the drone's during servoing:

- start: a random azimuth, a height of 0.5-3.5 m and 0.4-2.5 car half-lengths
  (~1-6 m) from the footprint (the mission's ellipse is 2 m out; inside
  ``sitl.datagen.viewpoints``' oblique ranges), the camera yawed at an aim point in the
  central half of the car's box;
- travel: a constant speed of 0.2-1.0 m/s (at most 30 % of it vertical), the
  direction of travel turning at up to 30 deg/s (an arc);
- heading: the drone re-aims its yaw at the car's bearing plus a slow wander of
  up to 10 deg, with a first-order lag (3 /s), its rate limited to 20 deg/s;
- shake: +-1 cm and +-0.5 deg sinusoids of 0.5-2.5 Hz with random phases on
  position, roll, tilt and yaw (the stabilised mount's residual motion).

A path is kept only if every frame is ``sitl.datagen.viewpoints.clear_of_car`` (above
0.2 m, 0.25 m from the hull) and projects the aim point inside the central 80 %
of the image (:func:`sitl.datagen.viewpoints.aim_in_image`); otherwise it is redrawn.
Each sample line carries ``"sequence": {"id": k, "frame": j}`` and ``stamp_s``
(``j`` frame periods); labels and keypoints are those of single views
(``sitl.datagen.dataset_render.render_sample``). Randomness: sequence ``k``'s car and scene draw
from ``default_rng([seed, 3, k])``, its path from ``default_rng([seed, 4, k])``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from config import SimConfig, load_sim_config
from control.geometry import PinholeCamera, Pose

from sitl.cars.car import build_car
from sitl.datagen.dataset import MAX_COUNT, car_and_size_options, dataset_camera, info_header, write_blocks
from sitl.datagen.dataset_cars import CarChoice, CarPool
from sitl.datagen.dataset_io import DatasetWriter
from sitl.datagen.dataset_render import CLUTTER_MARGIN_M, open_block, random_setup, render_sample
from sitl.render.render import SceneRenderer
from sitl.datagen.viewpoints import (MIN_CLEARANCE_M, MIN_HEIGHT_M, CarExtent, aim_in_image, camera_pose_car,
                                     clear_of_car, ray_distance_for_clearance)

STREAM_SEQUENCE, STREAM_PATH = 3, 4
DEFAULT_FRAMES = 20
FRAME_PERIOD_RANGE_S = (0.001, 1.0)
MAX_TRIES = 200  # path draws per sequence before giving up


@dataclass(frozen=True)
class PathRanges:
    """How a sequence's camera moves (module docstring); units in the names."""

    start_height_m: tuple[float, float] = (0.5, 3.5)
    start_distance_half_lengths: tuple[float, float] = (0.4, 2.5)  # ~1-6 m: the mission flies 2 m out
    speed_m_s: tuple[float, float] = (0.2, 1.0)
    vertical_fraction: float = 0.3  # |vertical speed| <= this fraction of the speed
    turn_rate_deg_s: float = 30.0  # of the direction of travel
    yaw_rate_deg_s: float = 20.0  # of the drone's heading (shake aside)
    yaw_gain_per_s: float = 3.0  # the heading's lag behind the car's bearing
    wander_deg: float = 10.0  # the heading's slow wander off the car's bearing
    wander_period_s: tuple[float, float] = (2.0, 6.0)
    aim_box_fraction: float = 0.5  # the aim point lies in this central fraction of the car's box
    aim_in_image_frac: float = 0.8
    shake_m: float = 0.01
    shake_deg: float = 0.5
    shake_hz: tuple[float, float] = (0.5, 2.5)

    def max_step(self, period_s: float) -> tuple[float, float]:
        """Bounds on the camera's motion from one frame to the next: (metres, radians).

        Travel moves at most ``speed * dt``; a shake ``A sin(2 pi f t)`` at most
        ``2 pi f A dt`` per axis (3 axes of position; roll, tilt and yaw add up
        on the rotation's angle, as does the heading's ``yaw_rate * dt``).
        """
        shake_rate = 2 * math.pi * self.shake_hz[1]
        step_m = (self.speed_m_s[1] + math.sqrt(3) * shake_rate * self.shake_m) * period_s
        step_rad = math.radians(self.yaw_rate_deg_s + 3 * shake_rate * self.shake_deg) * period_s
        return step_m, step_rad


@dataclass(frozen=True, eq=False)
class CameraPath:
    """A sequence's camera poses ``T_car_cam`` (optical frame in the car frame) and what drove them."""

    T_car_cam: tuple[Pose, ...]
    aim_car_m: np.ndarray
    speed_m_s: float
    climb_m_s: float  # up is positive
    turn_rate_rad_s: float
    yaw_rate_rad_s: np.ndarray  # (F,) the heading's rate into each frame (0 at frame 0), shake aside

    def describe(self, frame: int) -> dict:
        """The ``view`` of frame ``frame``'s sample line."""
        return {"kind": "sequence", "aim_car_m": [round(float(x), 5) for x in self.aim_car_m],
                "speed_m_s": round(self.speed_m_s, 4), "climb_m_s": round(self.climb_m_s, 4),
                "turn_rate_deg_s": round(math.degrees(self.turn_rate_rad_s), 4),
                "yaw_rate_deg_s": round(math.degrees(float(self.yaw_rate_rad_s[frame])), 4)}

    def farthest_m(self, extent: CarExtent) -> float:
        """The largest distance from the car's hull along the path."""
        return max(float(extent.distance_to_hull_m(T.t)) for T in self.T_car_cam)


class PathSampler:
    """Draws camera paths around one car that keep it in view (``tilt_rad``: the mount's tilt)."""

    def __init__(self, extent: CarExtent, tilt_rad: float, hfov_rad: float, vfov_rad: float,
                 ranges: PathRanges = PathRanges()):
        self.extent, self.tilt_rad, self.ranges = extent, tilt_rad, ranges
        self.hfov_rad, self.vfov_rad = hfov_rad, vfov_rad

    def sample(self, frames: int, period_s: float, rng: np.random.Generator) -> CameraPath:
        for _ in range(MAX_TRIES):
            path = self._draw(frames, period_s, rng)
            if self.valid(path):
                return path
        raise RuntimeError(f"no camera path of {frames} frames kept the car in view in {MAX_TRIES} tries; "
                           "use fewer --frames or a shorter --frame-period-s")

    def valid(self, path: CameraPath) -> bool:
        """Every frame clear of the car and the ground, the aim point inside the image's central part."""
        f = self.ranges.aim_in_image_frac
        return all(clear_of_car(self.extent, T.t) and aim_in_image(T, path.aim_car_m, self.hfov_rad, self.vfov_rad, f)
                   for T in path.T_car_cam)

    def _draw(self, frames: int, period_s: float, rng: np.random.Generator) -> CameraPath:
        e, rg = self.extent, self.ranges
        t = np.arange(frames) * period_s
        phi = rng.uniform(-math.pi, math.pi)
        d = rng.uniform(*rg.start_distance_half_lengths) * e.half_length_m
        r = ray_distance_for_clearance(phi, d, e.half_length_m, e.half_width_m)
        p0 = np.array([r * math.cos(phi), r * math.sin(phi), -rng.uniform(*rg.start_height_m)])
        half = np.array([e.half_length_m, e.half_width_m, 0.5 * e.height_m])
        aim = np.array([0.0, 0.0, -0.5 * e.height_m]) + rg.aim_box_fraction * half * rng.uniform(-1.0, 1.0, 3)
        speed = rng.uniform(*rg.speed_m_s)
        vertical = rng.uniform(-rg.vertical_fraction, rg.vertical_fraction)
        turn = math.radians(rng.uniform(-rg.turn_rate_deg_s, rg.turn_rate_deg_s))
        course = rng.uniform(-math.pi, math.pi) + turn * t
        horiz = speed * math.sqrt(1.0 - vertical ** 2)
        v = np.stack([horiz * np.cos(course), horiz * np.sin(course), np.full(frames, speed * vertical)], axis=1)
        p = p0 + period_s * np.vstack([np.zeros(3), np.cumsum(v[:-1], axis=0)])
        wander = math.radians(rg.wander_deg) * rng.uniform(-1.0, 1.0) * np.sin(
            2 * math.pi * t / rng.uniform(*rg.wander_period_s) + rng.uniform(0.0, 2 * math.pi))
        bearing = np.arctan2(aim[1] - p[:, 1], aim[0] - p[:, 0]) + wander
        yaw = follow_heading(bearing, period_s, rg.yaw_gain_per_s, math.radians(rg.yaw_rate_deg_s))
        shake = shake_offsets(t, rng, rg)
        poses = tuple(camera_pose_car(p[j] + shake[j, :3], yaw[j] + shake[j, 5], self.tilt_rad + shake[j, 4],
                                      shake[j, 3]) for j in range(frames))
        rate = np.concatenate([[0.0], np.diff(yaw) / period_s])
        return CameraPath(poses, aim, float(speed), float(-speed * vertical), turn, rate)


def follow_heading(bearing_rad: np.ndarray, period_s: float, gain_per_s: float, max_rate_rad_s: float) -> np.ndarray:
    """The heading chasing ``bearing`` (starting on it): each frame closes ``gain * dt`` of the wrapped
    error (at most all of it), at most ``max_rate * dt`` per frame."""
    yaw = np.empty(len(bearing_rad))
    yaw[0] = bearing_rad[0]
    k, limit = min(1.0, gain_per_s * period_s), max_rate_rad_s * period_s
    for j in range(1, len(yaw)):
        err = math.remainder(bearing_rad[j] - yaw[j - 1], 2 * math.pi)
        yaw[j] = yaw[j - 1] + min(max(k * err, -limit), limit)
    return yaw


def shake_offsets(t_s: np.ndarray, rng: np.random.Generator, ranges: PathRanges) -> np.ndarray:
    """(F, 6) shake: x, y, z (m), roll, tilt, yaw (rad); each ``A sin(2 pi f t + phase)``, f and phase random."""
    amplitude = np.array([ranges.shake_m] * 3 + [math.radians(ranges.shake_deg)] * 3)
    freq_hz = rng.uniform(*ranges.shake_hz, 6)
    phase = rng.uniform(0.0, 2 * math.pi, 6)
    return amplitude * np.sin(2 * math.pi * np.outer(t_s, freq_hz) + phase)


# --- the set -------------------------------------------------------------------------------


def synthesize_sequences(out_dir: str | Path, sequences: int, frames: int = DEFAULT_FRAMES, seed: int = 0,
                         cars: list[str] | None = None, exclude: tuple[str, ...] | list[str] = (),
                         size: tuple[int, int] | None = None, frame_period_s: float | None = None,
                         sim_cfg: SimConfig | None = None, progress: bool = True, command: str | None = None) -> dict:
    """Render ``sequences`` x ``frames`` labelled images into ``out_dir``; returns counts, timings, the rate.

    ``frame_period_s`` defaults to the camera's ``1 / rate_hz``; ``size`` and
    ``cars``/``exclude`` are as for ``sitl.datagen.dataset.synthesize`` (the cars cycle
    sequence by sequence).
    """
    for option, v in (("--sequences", sequences), ("--frames", frames), ("--seed", seed)):
        low = 0 if option == "--seed" else 1
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{option} must be an integer >= {low}, got {v!r}")
    if sequences * frames > MAX_COUNT:
        raise ValueError(f"--sequences x --frames must be at most {MAX_COUNT}, got {sequences} x {frames}")
    sim_cfg = load_sim_config() if sim_cfg is None else sim_cfg
    period_s = 1.0 / sim_cfg.camera.rate_hz if frame_period_s is None else frame_period_s
    lo, hi = FRAME_PERIOD_RANGE_S
    if isinstance(period_s, bool) or not isinstance(period_s, (int, float)) or not lo <= period_s <= hi:
        raise ValueError(f"--frame-period-s must be a number in {lo}..{hi}, got {period_s!r}")
    period_s = float(period_s)
    camera = dataset_camera(sim_cfg, size)
    pool = CarPool(cars, exclude)
    command = command or sequence_command(sequences, frames, seed, cars, exclude, size, frame_period_s)
    writer = DatasetWriter(Path(out_dir), sequence_info(camera, sim_cfg, sequences, frames, period_s, seed,
                                                        command, pool))
    timings = {"build_s": 0.0, "render_s": 0.0, "write_s": 0.0}

    def blocks():
        for k in range(sequences):
            rng = np.random.default_rng([seed, STREAM_SEQUENCE, k])
            choice = pool.choose(k, rng)
            yield render_sequence(choice, k, k * frames, frames, period_s, rng,
                                  np.random.default_rng([seed, STREAM_PATH, k]), camera, sim_cfg, writer, timings)

    result = write_blocks(writer, blocks(), timings, progress)
    return {**result, "sequences": sequences, "frames": frames}


def sequence_info(camera: PinholeCamera, sim_cfg: SimConfig, sequences: int, frames: int, period_s: float,
                  seed: int, command: str, pool: CarPool) -> dict:
    """``dataset.json`` of a sequence set: the single-view header with ``views`` the path and ``sequences``."""
    info = info_header(camera, sim_cfg, sequences * frames, seed, command, False, pool, frames)
    info["views"] = {"kind": "sequences", "path": dataclasses.asdict(PathRanges()), "min_height_m": MIN_HEIGHT_M,
                     "min_clearance_m": MIN_CLEARANCE_M}
    info["sequences"] = {"count": sequences, "frames": frames, "frame_period_s": period_s}
    return info


def render_sequence(choice: CarChoice, k: int, start: int, frames: int, period_s: float, rng: np.random.Generator,
                    path_rng: np.random.Generator, camera: PinholeCamera, sim_cfg: SimConfig, writer: DatasetWriter,
                    timings: dict):
    """Build sequence ``k``'s scene and path, then render, label and write its frames (yields each index)."""
    t0 = time.perf_counter()
    car = build_car(choice.spec)
    setup = random_setup(rng)
    extent = CarExtent.of(car)
    sampler = PathSampler(extent, math.radians(sim_cfg.camera.tilt_deg), camera.hfov_rad, camera.vfov_rad)
    path = sampler.sample(frames, period_s, path_rng)
    keepout_m = path.farthest_m(extent) + CLUTTER_MARGIN_M
    bs = open_block(choice, k, car, extent, setup, rng, camera, sim_cfg, keepout_m, writer)
    renderer = SceneRenderer(bs.scene, camera)
    timings["build_s"] += time.perf_counter() - t0
    with renderer:
        for j, T_car_cam in enumerate(path.T_car_cam):
            lead = {"sequence": {"id": k, "frame": j}, "stamp_s": round(j * period_s, 6)}
            render_sample(bs, renderer, T_car_cam, start + j, path.describe(j), writer, timings, lead)
            yield start + j


def sequence_command(sequences, frames, seed, cars, exclude, size, frame_period_s) -> str:
    """The ``mavinspect dataset synth --sequences`` line that rewrites this set (into any ``--out``)."""
    parts = ["mavinspect", "dataset", "synth", "--sequences", str(sequences), "--frames", str(frames),
             "--seed", str(seed)]
    if frame_period_s is not None:
        parts += ["--frame-period-s", repr(float(frame_period_s))]
    return " ".join(parts + car_and_size_options(cars, exclude, size))


def sequences_main(args, sim_cfg: SimConfig, size, cars, exclude) -> int:
    """``mavinspect dataset synth --sequences N`` (called by ``sitl.datagen.dataset.synth_main``)."""
    for option, given in (("--count", args.count is not None), ("--no-grid", args.no_grid)):
        if given:
            raise ValueError(f"{option} applies to independent views; --sequences sets the count "
                             "(--sequences x --frames) and the views (camera paths)")
    frames = DEFAULT_FRAMES if args.frames is None else args.frames
    command = sequence_command(args.sequences, frames, args.seed, cars, exclude, size, args.frame_period_s)
    if getattr(args, "config", None):
        command += f" --config {args.config}"
    result = synthesize_sequences(args.out, args.sequences, frames, args.seed, cars=cars, exclude=exclude,
                                  size=size, frame_period_s=args.frame_period_s, sim_cfg=sim_cfg, command=command)
    print(json.dumps(result))
    return 0


__all__ = ["CameraPath", "DEFAULT_FRAMES", "PathRanges", "PathSampler", "follow_heading", "sequences_main",
           "shake_offsets", "synthesize_sequences"]
