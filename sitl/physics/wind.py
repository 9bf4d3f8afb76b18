"""Wind as the drone's drag feels it: a steady air velocity plus horizontal gusts.

The quadrotor's drag is linear in its velocity through the air (``sitl.physics.quadrotor``), so wind
enters as the air's velocity ``w``: the drag force is ``-c (v - w)``. With ``c`` 0.35 N s/m and
1.5 kg, a 3 m/s wind pushes with about 1 N (0.7 m/s^2) until the velocity loop's integrator takes
it up, as a real autopilot's does.

Gusts are a first-order Gauss-Markov process per horizontal axis (the low-frequency part of the
Dryden turbulence model, MIL-F-8785C): ``g' = -g / T + sigma sqrt(2 / T) xi``, stepped exactly
(``g_{k+1} = a g_k + sigma sqrt(1 - a^2) n_k``, ``a = exp(-dt / T)``), stationary with standard
deviation ``sigma``. The process draws from a generator of its own (spawned from the world's, after
every other spawn), so a run's other random streams are the same with and without wind, and air
without gusts draws nothing.
"""

from __future__ import annotations

import numpy as np

from config import WindConfig


class Wind:
    """The air's NED velocity over time for one world (``step`` once per control period)."""

    def __init__(self, cfg: WindConfig, rng: np.random.Generator | None = None):
        """``rng``: the gusts' own generator (needed when ``cfg.gust_std_m_s`` > 0)."""
        if cfg.gust_std_m_s > 0 and rng is None:
            raise ValueError("Wind: gusts (gust_std_m_s > 0) need a generator")
        self.cfg = cfg
        heading = np.radians(cfg.toward_deg)
        self.steady_ned = cfg.speed_m_s * np.array([np.cos(heading), np.sin(heading), 0.0])
        self.still = cfg.speed_m_s == 0.0 and cfg.gust_std_m_s == 0.0
        self._rng = rng if cfg.gust_std_m_s > 0 else None
        self.gust_ned = np.zeros(3)
        if self._rng is not None:  # start from the stationary distribution
            self.gust_ned[:2] = cfg.gust_std_m_s * self._rng.standard_normal(2)

    def step(self, dt_s: float) -> None:
        if self._rng is None:
            return
        a = float(np.exp(-dt_s / self.cfg.gust_time_s))
        self.gust_ned[:2] = a * self.gust_ned[:2] + self.cfg.gust_std_m_s * np.sqrt(1.0 - a * a) * \
            self._rng.standard_normal(2)

    def velocity_ned(self) -> np.ndarray:
        """The air's velocity now (NED, m/s)."""
        return self.steady_ned + self.gust_ned
