"""Procedural cars: a typed shape spec (YAML), a random generator, and the geometry.

The car frame is FRD-like: origin on the ground under the car's centre, x forward
(toward the headlights), y to the car's right, z down; everything above the ground
has negative z. Lengths along x, widths along y, heights are metres above ground.

Profile (side view, x to the right, the front on the right)::

              B'________roof________B
             / rear            wind- \\
            /  window          shield \\
      _____A'                          A________
     | trunk        cabin                 hood  |   <- belt_height_m
     |______________________________________________|   <- ground_clearance_m
         (wheel)                    (wheel)

``A`` is ``hood_length_m`` behind the front, ``A'`` is ``trunk_length_m`` ahead of
the rear; the windshield and rear window rise over ``windshield_run_m`` and
``rear_window_run_m`` (0 = vertical). A pickup's trunk is its open bed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial import ConvexHull

from config import CONFIG_DIR, ConfigError, bounded, load_file
from config.category import Category, car_category

from sitl.cars.car_parts import Part, build_parts

Style = Literal["sedan", "hatchback", "suv", "van", "pickup", "sports", "city"]
# The styles `dataset synth` draws (the shipped networks' training data); sitl/cars/car_random.py adds
# the extremes the evaluation draws too (a low sports car, a tiny city car).
STYLES: tuple[str, ...] = ("sedan", "hatchback", "suv", "van", "pickup")
RGB = tuple[float, float, float]
TEMPLATE_CAR = "template"
CARS_DIR = CONFIG_DIR / "cars"


def _rgb(default: RGB):
    return bounded(default, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class CarSpec:
    """Shape parameters (metres) and colours (RGB in 0..1) of one procedural car.

    ``style`` names the kind of car; the shape comes from the numbers, except
    that a pickup's trunk is built as an open bed. ``sitl.cars.car_random.random_car`` draws
    style-typical numbers.
    """

    style: Style = "sedan"
    length_m: float = bounded(4.7, lo=2.5, hi=7.5)
    width_m: float = bounded(1.82, lo=1.3, hi=2.6)
    height_m: float = bounded(1.45, lo=0.9, hi=3.2)  # roof top above the ground
    belt_height_m: float = bounded(0.92, lo=0.4, hi=2.0)  # top of the lower body (hood, sills)
    ground_clearance_m: float = bounded(0.15, lo=0.03, hi=0.7)
    hood_length_m: float = bounded(1.1, lo=0.0, hi=3.5)  # front face -> windshield base
    trunk_length_m: float = bounded(0.9, lo=0.0, hi=3.5)  # rear face -> rear-window base (pickup: bed)
    windshield_run_m: float = bounded(0.75, lo=0.0, hi=2.0)  # horizontal run of the windshield
    rear_window_run_m: float = bounded(0.6, lo=0.0, hi=2.0)
    cabin_width_m: float = bounded(1.6, lo=0.8, hi=2.6)
    pillar_m: float = bounded(0.07, lo=0.02, hi=0.3)  # frame around each window
    bumper_depth_m: float = bounded(0.06, lo=0.0, hi=0.3)
    wheel_radius_m: float = bounded(0.33, lo=0.15, hi=0.7)
    wheel_width_m: float = bounded(0.22, lo=0.08, hi=0.5)
    track_m: float = bounded(1.62, lo=0.8, hi=2.6)  # between the wheels' mid-planes
    wheelbase_m: float = bounded(2.78, lo=1.2, hi=5.0)
    axle_offset_m: float = bounded(0.05, lo=-1.5, hi=1.5)  # wheelbase centre ahead of car centre
    headlight_width_m: float = bounded(0.3, lo=0.05, hi=0.8)
    headlight_height_m: float = bounded(0.11, lo=0.03, hi=0.4)
    headlight_inset_m: float = bounded(0.25, lo=0.03, hi=1.2)  # body side -> light centre
    headlight_z_m: float = bounded(0.74, lo=0.1, hi=1.8)  # light centre above ground
    taillight_width_m: float = bounded(0.28, lo=0.05, hi=0.8)
    taillight_height_m: float = bounded(0.12, lo=0.03, hi=0.4)
    taillight_inset_m: float = bounded(0.2, lo=0.03, hi=1.2)
    taillight_z_m: float = bounded(0.8, lo=0.1, hi=2.0)
    mirror_width_m: float = bounded(0.17, lo=0.04, hi=0.4)  # lateral
    mirror_height_m: float = bounded(0.11, lo=0.03, hi=0.3)
    mirror_depth_m: float = bounded(0.07, lo=0.02, hi=0.2)  # along x
    mirror_stalk_m: float = bounded(0.05, lo=0.0, hi=0.3)  # body side -> housing
    mirror_setback_m: float = bounded(0.22, lo=0.0, hi=1.5)  # behind the windshield base
    body_rgb: RGB = _rgb((0.62, 0.05, 0.06))
    window_rgb: RGB = _rgb((0.08, 0.12, 0.16))
    wheel_rgb: RGB = _rgb((0.06, 0.06, 0.06))
    hub_rgb: RGB = _rgb((0.55, 0.55, 0.58))
    headlight_rgb: RGB = _rgb((0.95, 0.95, 0.85))
    taillight_rgb: RGB = _rgb((0.8, 0.05, 0.05))
    mirror_rgb: RGB = _rgb((0.62, 0.05, 0.06))

    def __post_init__(self):
        for problem in _sanity_problems(self):
            raise ValueError(problem)

    # --- derived geometry, shared by build_car and the checks ---
    @property
    def cabin_height_m(self) -> float:
        return self.height_m - self.belt_height_m

    @property
    def roof_length_m(self) -> float:
        return (self.length_m - self.hood_length_m - self.trunk_length_m
                - self.windshield_run_m - self.rear_window_run_m)

    @property
    def axle_x_m(self) -> tuple[float, float]:
        """(front, rear) axle positions along x."""
        h = self.wheelbase_m / 2
        return self.axle_offset_m + h, self.axle_offset_m - h

    @property
    def wheel_outer_y_m(self) -> float:
        return self.track_m / 2 + self.wheel_width_m / 2


def _sanity_problems(s: CarSpec) -> list[str]:
    """Cross-field checks, each message naming the fields involved."""
    p = []
    half_l, half_w = s.length_m / 2, s.width_m / 2
    if s.belt_height_m - s.ground_clearance_m < 0.2:
        p.append(f"belt_height_m ({s.belt_height_m}) must be >= ground_clearance_m + 0.2")
    if s.cabin_height_m < 0.25:
        p.append(f"height_m ({s.height_m}) must be >= belt_height_m + 0.25 (the cabin)")
    if s.cabin_width_m > s.width_m:
        p.append(f"cabin_width_m ({s.cabin_width_m}) must be <= width_m ({s.width_m})")
    if s.roof_length_m < 0.3:
        p.append(f"roof too short ({s.roof_length_m:.2f} m): length_m - hood_length_m - trunk_length_m"
                 " - windshield_run_m - rear_window_run_m must be >= 0.3 (the cabin inside the body)")
    if s.style == "pickup" and s.trunk_length_m < 0.8:
        p.append(f"trunk_length_m ({s.trunk_length_m}) is a pickup's bed and must be >= 0.8")
    if not half_w < s.wheel_outer_y_m <= half_w + 0.08:
        p.append(f"track_m/2 + wheel_width_m/2 ({s.wheel_outer_y_m:.3f}) must be in "
                 f"(width_m/2, width_m/2 + 0.08] (wheels flush with the body side)")
    if s.track_m / 2 - s.wheel_width_m / 2 < 0.2:
        p.append("track_m too narrow for wheel_width_m")
    if 2 * s.wheel_radius_m >= s.belt_height_m:
        p.append(f"wheel_radius_m ({s.wheel_radius_m}) must be < belt_height_m / 2")
    if s.wheel_radius_m <= s.ground_clearance_m + 0.05:
        p.append(f"wheel_radius_m ({s.wheel_radius_m}) must be > ground_clearance_m + 0.05")
    front, rear = s.axle_x_m
    if front + s.wheel_radius_m > half_l - 0.05 or rear - s.wheel_radius_m < -half_l + 0.05:
        p.append("wheelbase_m and axle_offset_m put a wheel outside length_m")
    for name in ("headlight", "taillight"):
        w, h = getattr(s, f"{name}_width_m"), getattr(s, f"{name}_height_m")
        inset, z = getattr(s, f"{name}_inset_m"), getattr(s, f"{name}_z_m")
        if inset - w / 2 < 0.01 or inset + w / 2 > half_w - 0.02:
            p.append(f"{name}_inset_m ({inset}) with {name}_width_m ({w}) puts the light off the body")
        if z - h / 2 < s.ground_clearance_m + 0.03 or z + h / 2 > s.belt_height_m:
            p.append(f"{name}_z_m ({z}) with {name}_height_m ({h}) must lie between "
                     "ground_clearance_m + 0.03 and belt_height_m")
    if s.belt_height_m + 0.04 + s.mirror_height_m > s.height_m - 0.05:
        p.append("mirror_height_m too tall for the cabin")
    if s.mirror_setback_m + s.mirror_depth_m / 2 > s.length_m - s.hood_length_m - s.trunk_length_m:
        p.append("mirror_setback_m puts the mirror behind the cabin")
    return p


# --- loading -------------------------------------------------------------------------------


def shipped_car_names() -> list[str]:
    """Names of the cars in ``config/cars/`` (file stems), sorted."""
    return sorted(p.stem for p in CARS_DIR.glob("*.yaml"))


def evaluation_car_names() -> list[str]:
    """The shipped cars other than the template (the evaluation set)."""
    return [n for n in shipped_car_names() if n != TEMPLATE_CAR]


def is_car_path(name_or_path: str | Path) -> bool:
    """Whether a car argument names a YAML file (a path) rather than a shipped car."""
    text = str(name_or_path)
    return isinstance(name_or_path, Path) or "/" in text or text.endswith((".yaml", ".yml"))


def load_car(name_or_path: str | Path) -> CarSpec:
    """A shipped car by name (``config/cars/NAME.yaml``) or a YAML file by path.

    A path that does not exist but names a shipped file (``sedan.yaml``) loads that.
    """
    text = str(name_or_path)
    if is_car_path(name_or_path):
        path = Path(text)
        if not path.exists() and (CARS_DIR / path.name).is_file() and path.parent == Path("."):
            path = CARS_DIR / path.name
        return load_file(CarSpec, path)
    path = CARS_DIR / f"{text}.yaml"
    if not path.is_file():
        raise ConfigError(str(CARS_DIR), text,
                          f"unknown car (shipped: {', '.join(shipped_car_names())})")
    return load_file(CarSpec, path)


def car_yaml(spec: CarSpec, header: str = "") -> str:
    """``spec`` as a car YAML that :func:`load_car` reads back to an equal spec (floats at full
    precision, so a drawn car re-loads bit for bit); ``header`` lines become ``# `` comments."""
    import yaml

    doc = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(spec).items()}
    lines = "".join(f"# {line}\n" for line in header.splitlines())
    return lines + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


# --- the model -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CarModel:
    """The geometry of one car in its own frame (see the module docstring).

    ``keypoint_tolerance_m`` is how far in front of a keypoint its own part's
    surface may lie and the keypoint still count as visible (0.03 m for points on
    a face; a mirror's keypoint is the housing centre). ``keypoint_normals_car``
    are the outward unit normals of the faces the keypoints lie on (zero for the
    mirrors), so that keypoints seen edge-on can count as hidden.
    """

    spec: CarSpec
    parts: tuple[Part, ...]
    keypoints_car_m: dict[str, np.ndarray]
    keypoint_tolerance_m: dict[str, float]
    keypoint_normals_car: dict[str, np.ndarray]
    hull: ConvexHull3
    category: Category

    @property
    def hull_points_car_m(self) -> np.ndarray:
        return self.hull.vertices_m

    def distance_to_hull_m(self, p_car) -> float | np.ndarray:
        """Signed distance (m) from point(s) in the car frame to the convex hull; < 0 inside."""
        return self.hull.signed_distance_m(p_car)

    def keypoint_array_car_m(self) -> np.ndarray:
        """(14, 3) keypoints in the category's order."""
        return np.stack([self.keypoints_car_m[n] for n in self.category.keypoint_names])

    def parts_of(self, instance: str) -> list[Part]:
        return [p for p in self.parts if p.instance == instance]


def build_car(spec: CarSpec) -> CarModel:
    """Parts, keypoints and hull of ``spec`` in the car frame."""
    category = car_category()
    parts, keypoints, tolerance, normals = build_parts(spec)
    missing = set(category.instance_names[1:]) - {p.instance for p in parts}
    if missing or set(keypoints) != set(category.keypoint_names):
        raise AssertionError(f"car builder missed instances {missing} or keypoints")
    hull = ConvexHull3(np.concatenate([p.surface_points_car_m() for p in parts]))
    ordered = {n: keypoints[n] for n in category.keypoint_names}
    return CarModel(spec, tuple(parts), ordered, tolerance, normals, hull, category)


# --- convex hull ---------------------------------------------------------------------------


class ConvexHull3:
    """Signed distance to the convex hull of a point set (negative inside).

    Inside, the distance is the largest facet-plane offset (exact for a convex
    set); outside, it is the distance to the nearest hull triangle.
    """

    def __init__(self, points_m: np.ndarray):
        self.points_m = np.asarray(points_m, dtype=float)
        hull = ConvexHull(self.points_m)
        self.vertices_m = self.points_m[hull.vertices]
        self._planes = hull.equations  # (F, 4): n . x + d <= 0 inside, |n| = 1
        self._tris = self.points_m[hull.simplices]  # (F, 3, 3)

    def signed_distance_m(self, p_m) -> np.ndarray | float:
        p = np.asarray(p_m, dtype=float)
        pts = np.atleast_2d(p)
        plane = pts @ self._planes[:, :3].T + self._planes[:, 3]  # (N, F)
        out = plane.max(axis=1)
        outside = out > 0
        if outside.any():
            out[outside] = _min_dist_to_triangles(pts[outside], self._tris)
        return float(out[0]) if p.ndim == 1 else out


def _min_dist_to_triangles(p: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 3) to the nearest of the triangles (F, 3, 3)."""
    a, b, c = (tris[None, :, i, :] for i in range(3))
    q = closest_point_on_triangles(p[:, None, :], a, b, c)
    return np.linalg.norm(q - p[:, None, :], axis=-1).min(axis=1)


def closest_point_on_triangles(p, a, b, c) -> np.ndarray:
    """Closest point on triangle abc to p, broadcast (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < 1e-18, 1e-18, denom)
    v, w = vb / denom, vc / denom
    result = a + ab * v[..., None] + ac * w[..., None]  # interior
    # Edge and vertex regions, in reverse priority so the first true case wins.
    cases = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
         b + (c - b) * _safe_div(d4 - d3, (d4 - d3) + (d5 - d6))[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * _safe_div(d2, d2 - d6)[..., None]),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * _safe_div(d1, d1 - d3)[..., None]),
        ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, result.shape)),
        ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, result.shape)),
        ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, result.shape)),
    ]
    for mask, value in cases:
        result = np.where(mask[..., None], value, result)
    return result


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def _safe_div(n, d):
    return n / np.where(np.abs(d) < 1e-18, 1e-18, d)


from sitl.cars.car_random import ALL_STYLES, random_car  # noqa: E402  (it builds on CarSpec above)

__all__ = ["ALL_STYLES", "CarModel", "CarSpec", "STYLES", "TEMPLATE_CAR", "build_car", "car_yaml",
           "evaluation_car_names", "load_car", "random_car", "shipped_car_names"]
