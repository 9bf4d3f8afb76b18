"""The simulated rangefinders: rays from the body's centre, along a body axis or over a cone about it.

``Rangefinder.sample(now_s, state_of)`` gives the newest reading, taken every ``1 / rate_hz``
seconds; ``read(state)`` takes one now: it casts the rays through the MuJoCo scene (``mujoco.mj_ray``,
the drone's own body excluded) and returns the distance to the nearest surface hit, the ground or
the car, plus Gaussian noise; NaN outside ``[min_m, max_m]`` (what a real sensor reports as
"no reading"). Two are fitted (sitl/physics/vehicle.py): the downward lidar (one ray along the body's
down axis: the slant range, within 1.5 % of the vertical distance at an inspection flight's
< 10 deg tilts) and the forward time-of-flight ranger (a cone of rays about the body's forward
axis, its nearest hit: a multizone ToF sensor such as the VL53L5CX reports a distance per zone).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sitl.types import VehicleState

R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


DOWN_BODY = (0.0, 0.0, 1.0)
FORWARD_BODY = (1.0, 0.0, 0.0)


def cone_directions(axis_body, fov_deg: float = 0.0, rays: int = 1) -> np.ndarray:
    """Unit body-frame ray directions (N, 3): a ``rays`` x ``rays`` grid over the square that holds the
    cone of full angle ``fov_deg`` about ``axis_body`` (in the tangent plane at unit distance), those
    inside the cone; the axis alone for ``fov_deg`` 0 or one ray."""
    a = np.asarray(axis_body, float) / np.linalg.norm(axis_body)
    if fov_deg <= 0 or rays <= 1:
        return a[None]
    e1 = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    r = np.tan(np.radians(fov_deg) / 2.0)
    grid = np.linspace(-r, r, rays)
    uv = np.array([(u, v) for u in grid for v in grid if u * u + v * v <= r * r * (1 + 1e-9)])
    d = a[None] + uv[:, :1] * e1[None] + uv[:, 1:] * e2[None]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class Rangefinder:
    """Reads the distance from the drone's centre along ``directions_body`` (unit rows, body FRD; default:
    down) in ``model``/``data``, excluding body ``body_id``: the nearest hit of any ray."""

    def __init__(self, cfg, model: mujoco.MjModel, data: mujoco.MjData, body_id: int,
                 rng: np.random.Generator, directions_body=None):
        self.cfg, self.model, self.data, self.body_id, self.rng = cfg, model, data, int(body_id), rng
        self.directions_body = cone_directions(DOWN_BODY) if directions_body is None else np.asarray(directions_body, float)
        self._geom = np.zeros(1, np.int32)
        self._last: tuple[float, float] | None = None  # (time_s, reading)

    @property
    def limits_m(self) -> tuple[float, float] | None:
        """(min_m, max_m), or None when the drone has no rangefinder (``enabled: false``)."""
        return (self.cfg.min_m, self.cfg.max_m) if self.cfg.enabled else None

    def sample(self, now_s: float, state_of) -> float:
        """The reading of the sensor's latest measurement cycle (one per ``1 / rate_hz`` s); ``state_of()``
        gives the true state, asked only when a new measurement is due (telemetry is read every step)."""
        if self._last is None or now_s - self._last[0] >= 1.0 / self.cfg.rate_hz - 1e-9 or now_s < self._last[0]:
            self._last = (now_s, self.read(state_of()))
        return self._last[1]

    def true_range_m(self, state: VehicleState) -> float:
        """Noise-free distance along the nearest of the rays to a surface; inf when none hits."""
        start = R_ENU_NED @ np.asarray(state.position_m, float)
        dirs = (R_ENU_NED @ np.asarray(state.R_world_body, float) @ self.directions_body.T).T
        best = math.inf
        for ray in dirs:
            d = mujoco.mj_ray(self.model, self.data, start, ray / np.linalg.norm(ray), None, 1, self.body_id,
                              self._geom)
            best = d if 0 <= d < best else best
        return float(best)

    def read(self, state: VehicleState) -> float:
        """One noisy reading in metres, NaN when disabled or out of range."""
        if not self.cfg.enabled:
            return math.nan
        r = self.true_range_m(state)
        if not math.isfinite(r):
            return math.nan
        r += float(self.rng.normal(0.0, self.cfg.noise_m)) if self.cfg.noise_m > 0 else 0.0
        return r if self.cfg.min_m <= r <= self.cfg.max_m else math.nan
