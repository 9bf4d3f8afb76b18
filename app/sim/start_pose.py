"""Random start poses for simulated flights: on the ground, 5-9 m from the car, facing it.

``draw_start(car, seed, camera_cfg) -> (north_m, east_m, yaw_rad)`` in the local NED world
with the car's centre at the origin facing north (``sitl.physics.world.SimWorld``'s ``start``).
The bearing is uniform; the range from the car's centre is uniform in
``[min_range_m, max_range_m]``; the heading points at the car's centre plus a uniform error
of at most ``heading_error_deg``. A draw is kept only when, from the take-off height,
every hull vertex of the car projects inside the image with ``margin_px`` to spare and the
ground position is at least ``min_clearance_m`` from the hull; otherwise the next draw of the
same generator is tried (deterministic for a seed).
"""

from __future__ import annotations

import numpy as np

from config import CameraConfig
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z
from sitl.cars.car import CarModel, CarSpec, build_car, load_car

MAX_DRAWS = 200


def _car_model(car: CarModel | CarSpec | str) -> CarModel:
    if isinstance(car, CarModel):
        return car
    return build_car(load_car(car) if isinstance(car, str) else car)


def car_in_view(model: CarModel, start: tuple[float, float, float], camera_cfg: CameraConfig,
                altitude_m: float, margin_px: float = 10.0) -> bool:
    """Whether every hull vertex of the car (centred at the origin, facing north) projects
    inside the image, ``margin_px`` from its border, from ``start`` raised to ``altitude_m``."""
    camera = PinholeCamera.from_config(camera_cfg)
    north, east, yaw = start
    body = Pose(rot_z(yaw), np.array([north, east, -altitude_m]))
    T = T_world_cam(body, float(np.radians(camera_cfg.tilt_deg)), camera_cfg.position_body_m,
                    stabilised=camera_cfg.mount == "stabilised")
    uv, in_front = camera.project(T.inverse().apply(model.hull_points_car_m))
    if not np.all(in_front):
        return False
    return bool(np.all((uv[:, 0] >= margin_px) & (uv[:, 0] <= camera.width_px - margin_px)
                       & (uv[:, 1] >= margin_px) & (uv[:, 1] <= camera.height_px - margin_px)))


def draw_start(car: CarModel | CarSpec | str, seed: int, camera_cfg: CameraConfig, *,
               altitude_m: float = 2.5, min_range_m: float = 5.0, max_range_m: float = 9.0,
               heading_error_deg: float = 3.0, min_clearance_m: float = 2.0,
               margin_px: float = 10.0) -> tuple[float, float, float]:
    """A random ground start (north_m, east_m, yaw_rad) facing the car, the whole car in view."""
    if not 0 < min_range_m <= max_range_m:
        raise ValueError(f"draw_start: need 0 < min_range_m <= max_range_m, got {min_range_m}, {max_range_m}")
    if heading_error_deg < 0:
        raise ValueError(f"draw_start: heading_error_deg must be >= 0, got {heading_error_deg}")
    model = _car_model(car)
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        bearing = rng.uniform(-np.pi, np.pi)
        range_m = rng.uniform(min_range_m, max_range_m)
        north, east = range_m * np.cos(bearing), range_m * np.sin(bearing)
        yaw = float(np.arctan2(-east, -north) + np.radians(rng.uniform(-heading_error_deg, heading_error_deg)))
        yaw = float(np.angle(np.exp(1j * yaw)))
        start = (float(north), float(east), yaw)
        clearance = float(model.distance_to_hull_m(np.array([north, east, 0.0])))
        if clearance >= min_clearance_m and car_in_view(model, start, camera_cfg, altitude_m, margin_px):
            return start
    raise ValueError(f"draw_start: no start {min_range_m}-{max_range_m} m from car "
                     f"{model.spec.style!r} keeps it in view in {MAX_DRAWS} draws (seed {seed})")
