"""Camera viewpoints around a car for the synthetic training set (no rendering here).

Three kinds of view, all in the car frame (x forward, y right, z down, origin on
the ground under the car's centre), with the camera on a hovering drone: its
optical axis tilted down by the camera config's ``tilt_deg`` (a roll/pitch
stabilised mount), plus small random jitter of position, yaw and attitude.

- ``grid``: the paper's viewpoint grid (sec. 7.1.2: "32 x 6 x 3 viewpoint
  variations comprising 32 yaw variations, 6 height changes, and 3 discrete
  levels in depths"): 32 azimuths around the car, 6 heights above the ground and
  3 horizontal distances from the car's footprint, scaled by its half-length;
  the camera yaws toward the car's centre.
- ``oblique``: a random azimuth, height and distance, aimed at a random point
  of the car's box, so the car is off-centre or cut by the image border.
- ``closeup``: aimed near a random keypoint (a part) from 0.5-1.5 m; part-focused
  sets (``sitl.datagen.dataset_closeups``) take more of them, aim at named keypoints only
  and choose the distance range.

No view lies below ``MIN_HEIGHT_M`` or nearer than ``MIN_CLEARANCE_M`` to the
car's hull (so never inside the car); random views whose aim point would fall
outside the image are re-drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from control.geometry import Pose, R_body_cam, euler_to_R

MIN_HEIGHT_M = 0.2  # camera centre above the ground
MIN_CLEARANCE_M = 0.25  # camera centre to the car's hull (a drone's prop guard)
MAX_TRIES = 200  # rejection-sampling attempts per random view


@dataclass(frozen=True)
class ViewGrid:
    """The viewpoint grid: azimuths x heights x distances (sec. 7.1.2)."""

    yaw_count: int = 32
    heights_m: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    # Horizontal distance from the car's footprint, in car half-lengths.
    distances_half_lengths: tuple[float, ...] = (1.5, 3.0, 5.0)

    @property
    def size(self) -> int:
        return self.yaw_count * len(self.heights_m) * len(self.distances_half_lengths)

    def index(self, flat: int) -> tuple[int, int, int]:
        """(yaw, height, distance) indices of grid point ``flat`` (yaw-major order)."""
        nh, nd = len(self.heights_m), len(self.distances_half_lengths)
        if not 0 <= flat < self.size:
            raise IndexError(f"grid index {flat} outside 0..{self.size - 1}")
        return flat // (nh * nd), (flat // nd) % nh, flat % nd

    def azimuth_rad(self, yaw_index: int) -> float:
        return 2 * math.pi * yaw_index / self.yaw_count


@dataclass(frozen=True)
class ViewJitter:
    """Small random perturbations (uniform, +-) of every view."""

    position_m: float = 0.05
    yaw_deg: float = 3.0
    tilt_deg: float = 2.0  # pitch of the gimbal / body about the tilt
    roll_deg: float = 1.0


@dataclass(frozen=True)
class RandomViewRanges:
    """Ranges of the oblique and close-up views."""

    oblique_height_m: tuple[float, float] = (0.3, 4.5)
    oblique_distance_half_lengths: tuple[float, float] = (0.5, 6.0)
    closeup_distance_m: tuple[float, float] = (0.5, 1.5)
    closeup_keypoints: tuple[str, ...] | None = None  # aim at these only (None: every keypoint)
    closeup_aim_offset_m: float = 0.08  # the aim point lies this close to the keypoint
    # Random aim points must project inside this central fraction of the image.
    aim_in_image_frac: float = 0.8


@dataclass(frozen=True)
class ViewRequest:
    """What to render next: a kind, with its grid point (flat index) for grid views."""

    kind: str  # "grid", "oblique" or "closeup"
    grid_index: int | None = None


@dataclass(frozen=True)
class CarExtent:
    """What the sampler needs of a car: its box and its hull distance (car frame, metres)."""

    half_length_m: float
    half_width_m: float
    height_m: float
    keypoints_car_m: np.ndarray  # (K, 3)
    keypoint_names: tuple[str, ...]
    distance_to_hull_m: Callable[[np.ndarray], float]  # signed, negative inside

    def __post_init__(self):
        kp = np.asarray(self.keypoints_car_m, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "keypoints_car_m", kp)
        if len(self.keypoint_names) != len(kp):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(kp)} keypoints")
        if min(self.half_length_m, self.half_width_m, self.height_m) <= 0:
            raise ValueError("car extent must be positive")

    @staticmethod
    def of(car) -> "CarExtent":
        """From a ``sitl.cars.car.CarModel``: the box of its hull, its keypoints and hull distance."""
        pts = car.hull_points_car_m
        return CarExtent(float(np.abs(pts[:, 0]).max()), float(np.abs(pts[:, 1]).max()), float(-pts[:, 2].min()),
                         car.keypoint_array_car_m(), car.category.keypoint_names, car.distance_to_hull_m)


@dataclass(frozen=True, eq=False)
class Viewpoint:
    """A sampled camera pose ``T_car_cam`` (optical frame in the car frame) and how it arose."""

    kind: str
    T_car_cam: Pose
    aim_car_m: np.ndarray
    grid_index: int | None = None
    keypoint: str | None = None  # close-ups: the keypoint aimed at

    def describe(self, grid: ViewGrid, extent: CarExtent) -> dict:
        """JSON-ready summary (grid indices and their nominal values for grid views)."""
        out = {"kind": self.kind, "aim_car_m": _round(self.aim_car_m)}
        if self.grid_index is not None:
            iy, ih, idist = grid.index(self.grid_index)
            out["grid"] = {"index": self.grid_index, "yaw_index": iy, "height_index": ih,
                           "distance_index": idist, "azimuth_deg": round(math.degrees(grid.azimuth_rad(iy)), 4),
                           "height_m": grid.heights_m[ih],
                           "distance_m": round(grid.distances_half_lengths[idist] * extent.half_length_m, 4)}
        if self.keypoint is not None:
            out["keypoint"] = self.keypoint
        return out


# --- planning: which kinds of view, in which order ------------------------------------------

# Proportions of a set with the grid on (the rest are close-ups); with --no-grid, random only.
GRID_FRACTION = 0.6
OBLIQUE_FRACTION = 0.2
NO_GRID_OBLIQUE_FRACTION = 0.5


def view_proportions(use_grid: bool = True, closeup_fraction: float | None = None) -> dict[str, float]:
    """Fractions of grid, oblique and close-up views in a set.

    ``closeup_fraction`` (part-focused sets) replaces the default close-up
    share; the rest keeps the default ratio of grid to oblique views.
    """
    grid, oblique = (GRID_FRACTION, OBLIQUE_FRACTION) if use_grid else (0.0, NO_GRID_OBLIQUE_FRACTION)
    if closeup_fraction is None:
        return {"grid": grid, "oblique": oblique, "closeup": round(1.0 - grid - oblique, 9)}
    rest = (1.0 - closeup_fraction) / (grid + oblique)
    return {"grid": round(grid * rest, 9), "oblique": round(oblique * rest, 9), "closeup": closeup_fraction}


def plan_views(count: int, rng: np.random.Generator, grid: ViewGrid = ViewGrid(),
               use_grid: bool = True, closeup_fraction: float | None = None) -> list[ViewRequest]:
    """The kinds of ``count`` views in :func:`view_proportions`, shuffled (seeded).

    Grid views take whole passes over the grid (each pass in its own random
    order) and, for the remainder, a subsample of it in which every azimuth,
    height and distance appears about equally often (:func:`grid_subsample`).
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    share = view_proportions(use_grid, closeup_fraction)
    n_grid, n_oblique = round(share["grid"] * count), round(share["oblique"] * count)
    n_close = count - n_grid - n_oblique
    requests = [ViewRequest("grid", int(i)) for i in grid_subsample(n_grid, rng, grid)]
    requests += [ViewRequest("oblique")] * n_oblique + [ViewRequest("closeup")] * n_close
    order = rng.permutation(len(requests))
    return [requests[i] for i in order]


def grid_subsample(n: int, rng: np.random.Generator, grid: ViewGrid = ViewGrid()) -> np.ndarray:
    """``n`` flat grid indices: whole passes over the grid, then an even subsample of it."""
    passes, rest = divmod(n, grid.size)
    out = [rng.permutation(grid.size) for _ in range(passes)]
    if rest:
        out.append(_balanced_subsample(rest, rng, grid))
    return np.concatenate(out) if out else np.zeros(0, dtype=int)


def _balanced_subsample(n: int, rng: np.random.Generator, grid: ViewGrid) -> np.ndarray:
    """``n < grid.size`` distinct grid points, even in yaw, height and distance.

    Azimuths follow an even stride with a random offset (each appears
    ``n / 32`` times, +-1); for each, the free (height, distance) pair whose
    height and distance have been used least so far is taken, ties broken at
    random. A plain stride over the flat index would alias (e.g. 96 of 576
    points would all share 3 of the 6 heights).
    """
    nh, nd = len(grid.heights_m), len(grid.distances_half_lengths)
    yaws = np.floor((np.arange(n) + rng.uniform()) * grid.yaw_count / n).astype(int) % grid.yaw_count
    used = np.zeros((grid.yaw_count, nh, nd), dtype=bool)
    count_h, count_d = np.zeros(nh), np.zeros(nd)
    out = np.empty(n, dtype=int)
    for k, iy in enumerate(yaws):
        score = count_h[:, None] + count_d[None, :] + rng.uniform(0.0, 0.5, (nh, nd))
        score[used[iy]] = np.inf
        ih, idist = np.unravel_index(int(np.argmin(score)), score.shape)
        used[iy, ih, idist] = True
        count_h[ih] += 1
        count_d[idist] += 1
        out[k] = (iy * nh + ih) * nd + idist
    return out


# --- sampling a view for a given car --------------------------------------------------------


class ViewSampler:
    """Turns view requests into camera poses around one car.

    ``tilt_rad`` is the camera's downward tilt (the stabilised mount);
    ``hfov_rad``/``vfov_rad`` are the camera's fields of view, used to keep
    random aim points inside the image.
    """

    def __init__(self, extent: CarExtent, tilt_rad: float, hfov_rad: float, vfov_rad: float,
                 grid: ViewGrid = ViewGrid(), jitter: ViewJitter = ViewJitter(),
                 ranges: RandomViewRanges = RandomViewRanges()):
        self.extent, self.tilt_rad = extent, tilt_rad
        self.hfov_rad, self.vfov_rad = hfov_rad, vfov_rad
        self.grid, self.jitter, self.ranges = grid, jitter, ranges
        self.closeup_indices = closeup_indices(extent.keypoint_names, ranges.closeup_keypoints)

    def sample(self, request: ViewRequest, rng: np.random.Generator) -> Viewpoint:
        if request.kind == "grid":
            return self.grid_view(request.grid_index, rng)
        if request.kind == "oblique":
            return self._rejection(self._oblique_try, rng)
        if request.kind == "closeup":
            return self._rejection(self._closeup_try, rng)
        raise ValueError(f"unknown view kind {request.kind!r} (known: grid, oblique, closeup)")

    def grid_view(self, flat: int, rng: np.random.Generator) -> Viewpoint:
        """Grid point ``flat``, the camera yawed toward the car's centre, jittered."""
        iy, ih, idist = self.grid.index(flat)
        phi = self.grid.azimuth_rad(iy)
        d = self.grid.distances_half_lengths[idist] * self.extent.half_length_m
        r = ray_distance_for_clearance(phi, d, self.extent.half_length_m, self.extent.half_width_m)
        p = np.array([r * math.cos(phi), r * math.sin(phi), -self.grid.heights_m[ih]])
        aim = np.array([0.0, 0.0, -0.5 * self.extent.height_m])
        view = self._pose(p, aim, rng, "grid", grid_index=flat)
        if not self._valid_position(view.T_car_cam.t):  # jitter cannot reach the hull; be sure
            view = self._pose(p, aim, None, "grid", grid_index=flat)
        return view

    # --- random views ----------------------------------------------------------------------

    def _oblique_try(self, rng: np.random.Generator) -> Viewpoint:
        e, rg = self.extent, self.ranges
        phi = rng.uniform(-math.pi, math.pi)
        d = rng.uniform(*rg.oblique_distance_half_lengths) * e.half_length_m
        r = ray_distance_for_clearance(phi, d, e.half_length_m, e.half_width_m)
        h = rng.uniform(*rg.oblique_height_m)
        aim = rng.uniform([-e.half_length_m, -e.half_width_m, -e.height_m], [e.half_length_m, e.half_width_m, 0.0])
        p = np.array([r * math.cos(phi), r * math.sin(phi), -h])
        return self._pose(p, aim, rng, "oblique")

    def _closeup_try(self, rng: np.random.Generator) -> Viewpoint:
        e, rg = self.extent, self.ranges
        k = self.closeup_indices[int(rng.integers(len(self.closeup_indices)))]  # all: the same draws as before
        kp = e.keypoints_car_m[k]
        aim = kp + rng.uniform(-rg.closeup_aim_offset_m, rg.closeup_aim_offset_m, 3)
        outward = math.atan2(kp[1] / e.half_width_m, kp[0] / e.half_length_m)
        az = outward + rng.uniform(-math.radians(60), math.radians(60))
        # Depression of the line of sight, kept inside the vertical field of view.
        half_v = 0.5 * self.vfov_rad * rg.aim_in_image_frac
        depression = self.tilt_rad + rng.uniform(-half_v, half_v)
        dist = rng.uniform(*rg.closeup_distance_m)
        horiz = dist * math.cos(depression)
        p = aim + np.array([horiz * math.cos(az), horiz * math.sin(az), -dist * math.sin(depression)])
        return self._pose(p, aim, rng, "closeup", keypoint=e.keypoint_names[k])

    def _rejection(self, draw: Callable[[np.random.Generator], Viewpoint], rng: np.random.Generator) -> Viewpoint:
        for _ in range(MAX_TRIES):
            view = draw(rng)
            if self._valid_position(view.T_car_cam.t) and self._aim_in_image(view):
                return view
        raise RuntimeError(f"no valid view found in {MAX_TRIES} tries (car too large for the ranges?)")

    # --- pose and checks -------------------------------------------------------------------

    def _pose(self, p_car_m: np.ndarray, aim_car_m: np.ndarray, rng: np.random.Generator | None,
              kind: str, **extra) -> Viewpoint:
        """Camera at ``p`` yawed toward ``aim``, tilted by the mount, with jitter (none if rng is None)."""
        j = self.jitter
        u = rng.uniform(-1.0, 1.0, 6) if rng is not None else np.zeros(6)
        p = np.asarray(p_car_m, dtype=float) + j.position_m * u[:3]
        yaw = math.atan2(aim_car_m[1] - p[1], aim_car_m[0] - p[0]) + math.radians(j.yaw_deg) * u[3]
        tilt = self.tilt_rad + math.radians(j.tilt_deg) * u[4]
        T_car_cam = camera_pose_car(p, yaw, tilt, math.radians(j.roll_deg) * u[5])
        return Viewpoint(kind, T_car_cam, np.asarray(aim_car_m, float), **extra)

    def _valid_position(self, p_car_m: np.ndarray) -> bool:
        return clear_of_car(self.extent, p_car_m)

    def _aim_in_image(self, view: Viewpoint) -> bool:
        return aim_in_image(view.T_car_cam, view.aim_car_m, self.hfov_rad, self.vfov_rad,
                            self.ranges.aim_in_image_frac)


def closeup_indices(keypoint_names: tuple[str, ...], chosen: tuple[str, ...] | None) -> tuple[int, ...]:
    """Indices of the close-ups' keypoints (``chosen``, or all); an unknown name is an error listing the known."""
    if chosen is None:
        return tuple(range(len(keypoint_names)))
    unknown = [n for n in chosen if n not in keypoint_names]
    if unknown or not chosen:
        raise ValueError(f"--closeup-keypoints: unknown keypoint(s) {', '.join(unknown) or '(none given)'} "
                         f"(known: {', '.join(keypoint_names)})")
    return tuple(keypoint_names.index(n) for n in dict.fromkeys(chosen))


def camera_pose_car(p_car_m: np.ndarray, yaw_rad: float, tilt_rad: float, roll_rad: float = 0.0) -> Pose:
    """``T_car_cam`` of a drone at ``p`` with heading ``yaw`` and roll; the mount tilts the camera down."""
    R_car_body = euler_to_R(roll_rad, 0.0, yaw_rad)
    return Pose(R_car_body @ R_body_cam(tilt_rad), np.asarray(p_car_m, dtype=float))


def clear_of_car(extent: CarExtent, p_car_m: np.ndarray) -> bool:
    """At least ``MIN_HEIGHT_M`` above the ground and ``MIN_CLEARANCE_M`` from the car's hull."""
    return bool(-p_car_m[2] >= MIN_HEIGHT_M and float(extent.distance_to_hull_m(p_car_m)) >= MIN_CLEARANCE_M)


def aim_in_image(T_car_cam: Pose, aim_car_m: np.ndarray, hfov_rad: float, vfov_rad: float, frac: float) -> bool:
    """Whether ``aim`` is in front of the camera and projects inside the central ``frac`` of the image."""
    p_cam = T_car_cam.inverse() @ np.asarray(aim_car_m, dtype=float)
    if p_cam[2] <= 0.05:
        return False
    return bool(abs(p_cam[0] / p_cam[2]) <= frac * math.tan(hfov_rad / 2)
                and abs(p_cam[1] / p_cam[2]) <= frac * math.tan(vfov_rad / 2))


def footprint_distance_m(x: float, y: float, half_length_m: float, half_width_m: float) -> float:
    """Horizontal distance from (x, y) to the car's footprint rectangle (0 inside)."""
    return math.hypot(max(abs(x) - half_length_m, 0.0), max(abs(y) - half_width_m, 0.0))


def ray_distance_for_clearance(phi_rad: float, clearance_m: float, half_length_m: float,
                               half_width_m: float) -> float:
    """Range ``r`` along azimuth ``phi`` from the centre at which the footprint is ``clearance_m`` away.

    The footprint distance grows monotonically along the ray once outside, so
    a bisection converges; 50 halvings are far below a millimetre.
    """
    c, s = math.cos(phi_rad), math.sin(phi_rad)
    lo, hi = 0.0, half_length_m + half_width_m + clearance_m + 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if footprint_distance_m(mid * c, mid * s, half_length_m, half_width_m) < clearance_m:
            lo = mid
        else:
            hi = mid
    return hi


def _round(v) -> list[float]:
    return [round(float(x), 5) for x in np.asarray(v).ravel()]
