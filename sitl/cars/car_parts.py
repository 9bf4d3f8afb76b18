"""Car parts as geoms, and hull maths (the category itself is ``config.category``).

A :class:`Part` is one MuJoCo
geom in the car frame (FRD-like: x forward, y right, z down, origin on the ground
under the car's centre). :func:`build_parts` makes a car's geoms and keypoints
from its :class:`sitl.cars.car.CarSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from control.geometry import rot_x

GeomType = Literal["box", "cylinder", "ellipsoid", "capsule"]


# --- parts ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Part:
    """One geom of the car, in the car frame.

    ``size`` follows MuJoCo: box half-extents (3); cylinder/capsule (radius,
    half-length) along the part's own z axis; ellipsoid semi-axes (3).
    ``R_car_part`` is the rotation of the geom frame in the car frame.
    """

    name: str
    instance: str
    geom_type: GeomType
    size: tuple[float, ...]
    pos_car_m: np.ndarray
    R_car_part: np.ndarray
    rgba: tuple[float, float, float, float]

    def __post_init__(self):
        object.__setattr__(self, "pos_car_m", np.asarray(self.pos_car_m, dtype=float).reshape(3))
        object.__setattr__(self, "R_car_part", np.asarray(self.R_car_part, dtype=float).reshape(3, 3))
        if any(s <= 0 for s in self.size):
            raise ValueError(f"part {self.name}: sizes must be positive, got {self.size}")

    def surface_points_car_m(self, n_ring: int = 16) -> np.ndarray:
        """Points on the part whose convex hull contains it (corners or rim samples)."""
        s = self.size
        if self.geom_type in ("box", "ellipsoid"):
            signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
            local = signs * np.asarray(s[:3])
        else:
            r, h = s[0], s[1]
            a = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
            ring = np.stack([r * np.cos(a), r * np.sin(a)], -1) / np.cos(np.pi / n_ring)
            if self.geom_type == "capsule":
                h = h + r
            local = np.concatenate([np.c_[ring, np.full(n_ring, z)] for z in (-h, h)])
        return local @ self.R_car_part.T + self.pos_car_m


def box_part(name, instance, half_m, pos_m, rgb, R=None) -> Part:
    return Part(name, instance, "box", tuple(float(h) for h in half_m), np.asarray(pos_m, float),
                np.eye(3) if R is None else R, (*rgb, 1.0))


# --- the car's parts from its spec ---------------------------------------------------------

WINDOW_T_M = 0.012  # thickness of window and light geoms
FACE_TOL_M = 0.03  # visibility tolerance of a keypoint on a face


def build_parts(s) -> tuple[list[Part], dict[str, np.ndarray], dict[str, float], dict[str, np.ndarray]]:
    """Geoms, keypoints, keypoint tolerances and keypoint normals of a :class:`sitl.cars.car.CarSpec`.

    Each keypoint is on its own part's surface, with that face's outward unit
    normal, except a mirror's: the housing's centre (tolerance: its largest
    half-extent plus 2 cm; normal zero, as it is seen from every side).
    """
    parts = _lower_body(s) + _wheels(s) + _lights(s)
    cabin, kps, normals = _cabin(s)
    mirrors, mirror_kps, mirror_tol = _mirrors(s)
    parts += cabin + mirrors
    kps.update(_wheel_keypoints(s))
    kps.update(_light_keypoints(s))
    kps.update(mirror_kps)
    tol = {name: FACE_TOL_M for name in kps}
    tol.update(mirror_tol)
    for name, p in kps.items():
        if name.startswith("wheel_"):
            normals[name] = np.array([0.0, np.sign(p[1]), 0.0])
        elif name.startswith(("headlight_", "taillight_")):
            normals[name] = np.array([np.sign(p[0]), 0.0, 0.0])
        elif name.startswith("mirror_"):
            normals[name] = np.zeros(3)
    return parts, kps, tol, normals


def _span_box(name, instance, lo, hi, rgb) -> Part:
    """An axis-aligned box between corners ``lo`` and ``hi`` (car frame)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return box_part(name, instance, np.abs(hi - lo) / 2, (lo + hi) / 2, rgb)


def _lower_body(s) -> list[Part]:
    hl, hw = s.length_m / 2, s.width_m / 2
    zb, zc = -s.belt_height_m, -s.ground_clearance_m
    rgb = s.body_rgb
    if s.style == "pickup":
        x_bed = -hl + s.trunk_length_m
        wall = 0.06
        floor = max(s.ground_clearance_m + 0.35 * (s.belt_height_m - s.ground_clearance_m),
                    2 * s.wheel_radius_m + 0.03)  # above the wheels: no wheel wells in the bed
        z_floor = -min(floor, s.belt_height_m - 0.1)
        parts = [
            _span_box("body_front", "body", (x_bed, -hw, zb), (hl, hw, zc), rgb),
            _span_box("bed_floor", "body", (-hl, -hw, z_floor), (x_bed, hw, zc), rgb),
            _span_box("bed_wall_l", "body", (-hl, -hw, zb), (x_bed, -hw + wall, z_floor), rgb),
            _span_box("bed_wall_r", "body", (-hl, hw - wall, zb), (x_bed, hw, z_floor), rgb),
            _span_box("tailgate", "body", (-hl, -hw + wall, zb), (-hl + wall, hw - wall, z_floor), rgb),
        ]
    else:
        parts = [_span_box("body_lower", "body", (-hl, -hw, zb), (hl, hw, zc), rgb)]
    bumper_rgb = tuple(0.75 * c for c in rgb)
    for end, sign, light in (("front", 1, "headlight"), ("rear", -1, "taillight")):
        top = getattr(s, f"{light}_z_m") - getattr(s, f"{light}_height_m") / 2 - 0.03
        bottom = s.ground_clearance_m + 0.03
        if s.bumper_depth_m > 0 and top - bottom > 0.05:
            x0, x1 = sign * (hl - 0.05), sign * (hl + s.bumper_depth_m)
            parts.append(_span_box(f"bumper_{end}", "body", (min(x0, x1), -hw + 0.02, -top),
                                   (max(x0, x1), hw - 0.02, -bottom), bumper_rgb))
    return parts


def _slab(a_xz, b_xz, out_sign: float, width_m: float, thick_m: float):
    """A box whose outer face is the strip from a to b (x-z profile points), full width.

    Returns (centre, R_car_part, half_sizes, unit vector b->a, outward normal).
    """
    a, b = np.array([a_xz[0], 0.0, a_xz[1]]), np.array([b_xz[0], 0.0, b_xz[1]])
    length = float(np.linalg.norm(b - a))
    d = (b - a) / length
    n = np.cross(d, [0.0, 1.0, 0.0])
    if n[0] * out_sign < 0:
        d, n = -d, -n
    R = np.column_stack([d, [0.0, 1.0, 0.0], n])
    centre = (a + b) / 2 - n * thick_m / 2
    return centre, R, (length / 2, width_m / 2, thick_m / 2), (a - b) / length, n, a, b


def _cabin(s) -> tuple[list[Part], dict[str, np.ndarray], dict[str, np.ndarray]]:
    hl, cw, h, pil = s.length_m / 2, s.cabin_width_m, s.cabin_height_m, s.pillar_m
    x_fb, x_rb = hl - s.hood_length_m, -hl + s.trunk_length_m
    zb, zr = -s.belt_height_m, -s.height_m
    x_roof_f, x_roof_r = x_fb - s.windshield_run_m, x_rb + s.rear_window_run_m
    parts = [_span_box("cabin_roof", "body", (x_roof_r, -cw / 2, zr), (x_roof_f, cw / 2, zb), s.body_rgb)]
    kps, normals = {}, {}
    for tag, a, b, out, run, kp in (
            ("windshield", (x_fb, zb), (x_roof_f, zr), 1.0, s.windshield_run_m, "windshield"),
            ("rear_window", (x_rb, zb), (x_roof_r, zr), -1.0, s.rear_window_run_m, "rearwindow")):
        length = np.hypot(run, h)
        thick = max(0.06, run * h / length + 0.03)
        c, R, half, to_a, n, a3, b3 = _slab(a, b, out, cw, thick)
        parts.append(Part(f"cabin_{tag}_frame", "body", "box", half, c, R, (*s.body_rgb, 1.0)))
        win_half = (half[0] - pil, half[1] - pil, WINDOW_T_M / 2)
        parts.append(Part(f"{tag}", "window", "box", win_half, (a3 + b3) / 2 + n * WINDOW_T_M / 2,
                          R, (*s.window_rgb, 1.0)))
        corner = b3 + to_a * (pil + 0.02) + n * WINDOW_T_M
        for side, sign in (("l", -1.0), ("r", 1.0)):
            kps[f"{kp}_u{side}"] = corner + np.array([0.0, sign * (cw / 2 - pil - 0.02), 0.0])
            normals[f"{kp}_u{side}"] = n
    parts += _side_windows(s, x_fb, x_rb, zb, zr)
    return parts, kps, normals


def _side_windows(s, x_fb, x_rb, zb, zr) -> list[Part]:
    """Side windows: rectangles inside the cabin's side trapezoid, split by B/C pillars."""
    h, pil, cw = s.cabin_height_m, s.pillar_m, s.cabin_width_m
    top = h - pil
    x_front = x_fb - s.windshield_run_m * top / h - pil
    x_rear = x_rb + s.rear_window_run_m * top / h + pil
    span = x_front - x_rear
    if span < 0.2:
        return []
    n = max(1, int(round(span / 1.15)))
    gap = 0.08 if n > 1 else 0.0
    each = (span - gap * (n - 1)) / n
    parts = []
    for side, sign in (("l", -1.0), ("r", 1.0)):
        for i in range(n):
            x0 = x_rear + i * (each + gap)
            y = sign * (cw / 2 + WINDOW_T_M / 2)
            parts.append(box_part(f"side_window_{side}{i}", "window", (each / 2, WINDOW_T_M / 2, (top - pil) / 2),
                                  (x0 + each / 2, y, zb - pil - (top - pil) / 2), s.window_rgb))
    return parts


WHEELS = (("lf", 0, -1.0), ("rf", 0, 1.0), ("lb", 1, -1.0), ("rb", 1, 1.0))


HUB_RADIUS = 0.55  # of the wheel radius
HUB_PROUD_M = 0.006  # how far the hub stands out of the tyre's outer face


def _wheels(s) -> list[Part]:
    """A tyre and a hub per wheel (both the wheel's instance)."""
    R = rot_x(np.pi / 2)  # cylinder axis (local z) along the car's y
    parts = []
    for tag, axle, sign in WHEELS:
        x, r = s.axle_x_m[axle], s.wheel_radius_m
        parts.append(Part(f"wheel_{tag}", f"wheel_{tag}", "cylinder", (r, s.wheel_width_m / 2),
                          (x, sign * s.track_m / 2, -r), R, (*s.wheel_rgb, 1.0)))
        hub_y = sign * (s.wheel_outer_y_m + HUB_PROUD_M / 2 - 0.01)
        parts.append(Part(f"hub_{tag}", f"wheel_{tag}", "cylinder", (HUB_RADIUS * r, 0.01 + HUB_PROUD_M / 2),
                          (x, hub_y, -r), R, (*s.hub_rgb, 1.0)))
    return parts


def _wheel_keypoints(s) -> dict[str, np.ndarray]:
    """Wheel centres on the outer face (the hub's)."""
    y = s.wheel_outer_y_m + HUB_PROUD_M
    return {f"wheel_{tag}": np.array([s.axle_x_m[axle], sign * y, -s.wheel_radius_m])
            for tag, axle, sign in WHEELS}


def _light_geometry(s):
    """(instance, centre, half sizes, keypoint) of the four lights."""
    out = []
    hl, hw = s.length_m / 2, s.width_m / 2
    for light, xs in (("headlight", 1.0), ("taillight", -1.0)):
        w, hgt = getattr(s, f"{light}_width_m"), getattr(s, f"{light}_height_m")
        inset, z = getattr(s, f"{light}_inset_m"), getattr(s, f"{light}_z_m")
        for side, ys in (("l", -1.0), ("r", 1.0)):
            centre = np.array([xs * (hl + WINDOW_T_M / 2), ys * (hw - inset), -z])
            kp = centre + np.array([xs * WINDOW_T_M / 2, 0.0, 0.0])
            out.append((f"{light}_{side}", centre, (WINDOW_T_M / 2, w / 2, hgt / 2), kp))
    return out


def _lights(s) -> list[Part]:
    return [box_part(inst, inst, half, c, getattr(s, inst.split("_")[0] + "_rgb"))
            for inst, c, half, _ in _light_geometry(s)]


def _light_keypoints(s) -> dict[str, np.ndarray]:
    return {inst: kp for inst, _, _, kp in _light_geometry(s)}


def _mirrors(s):
    """Mirror housings on stalks near the A-pillars; keypoint = housing centre."""
    hl, hw, cw = s.length_m / 2, s.width_m / 2, s.cabin_width_m
    x = hl - s.hood_length_m - s.mirror_setback_m
    z = -(s.belt_height_m + 0.04 + s.mirror_height_m / 2)
    half = (s.mirror_depth_m / 2, s.mirror_width_m / 2, s.mirror_height_m / 2)
    parts, kps, tol = [], {}, {}
    for side, sign in (("l", -1.0), ("r", 1.0)):
        inst = f"mirror_{side}"
        y_house = sign * (hw + s.mirror_stalk_m + s.mirror_width_m / 2)
        y0, y1 = cw / 2 - 0.02, hw + s.mirror_stalk_m + 0.005
        stalk_half = (min(0.025, half[0]), (y1 - y0) / 2, 0.015)
        stalk_z = z + s.mirror_height_m / 4
        parts.append(box_part(f"{inst}_stalk", inst, stalk_half, (x, sign * (y0 + y1) / 2, stalk_z),
                              s.mirror_rgb))
        parts.append(box_part(f"{inst}_housing", inst, half, (x, y_house, z), s.mirror_rgb))
        kps[inst] = np.array([x, y_house, z])
        tol[inst] = max(half) + 0.02
    return parts, kps, tol
