"""The simulated downward rangefinder: a ray from the body's centre along its down axis.

``Rangefinder.sample(now_s, state_of)`` gives the newest reading, taken every ``1 / rate_hz``
seconds; ``read(state)`` takes one now: it casts the ray through the MuJoCo scene (``mujoco.mj_ray``, the
drone's own body excluded) and returns the distance to the first surface, the ground or the
car, plus Gaussian noise; NaN outside ``[min_m, max_m]`` (what a real lidar reports as
"no reading"). The range is the slant range along the tilted body axis, as a body-fixed
sensor measures it; at the tilts of an inspection flight (< 10 deg) it is within 1.5 % of
the vertical distance.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from config import RangefinderConfig

from .types import VehicleState

R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


class Rangefinder:
    """Reads the distance below the drone in ``model``/``data``, excluding body ``body_id``."""

    def __init__(self, cfg: RangefinderConfig, model: mujoco.MjModel, data: mujoco.MjData, body_id: int,
                 rng: np.random.Generator):
        self.cfg, self.model, self.data, self.body_id, self.rng = cfg, model, data, int(body_id), rng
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
        """Noise-free distance along the body's down axis to the first surface; inf when none."""
        start = R_ENU_NED @ np.asarray(state.position_m, float)
        down = R_ENU_NED @ (np.asarray(state.R_world_body, float) @ np.array([0.0, 0.0, 1.0]))
        d = mujoco.mj_ray(self.model, self.data, start, down / np.linalg.norm(down), None, 1, self.body_id,
                          self._geom)
        return math.inf if d < 0 else float(d)

    def read(self, state: VehicleState) -> float:
        """One noisy reading in metres, NaN when disabled or out of range."""
        if not self.cfg.enabled:
            return math.nan
        r = self.true_range_m(state)
        if not math.isfinite(r):
            return math.nan
        r += float(self.rng.normal(0.0, self.cfg.noise_m)) if self.cfg.noise_m > 0 else 0.0
        return r if self.cfg.min_m <= r <= self.cfg.max_m else math.nan
