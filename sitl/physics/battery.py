"""A LiPo pack that drains with flight time and load.

Current: ``I = I_avionics + I_motors_hover * load ** 1.5`` where ``load`` is
thrust over hover thrust (momentum theory: rotor power grows as thrust^1.5),
and ``I_motors_hover`` is chosen so that a full pack lasts
``hover_endurance_s`` at hover: ``I_hover_total = capacity / endurance``.
Voltage: a per-cell open-circuit curve of the state of charge (a typical LiPo
discharge shape, scaled between ``empty_cell_v`` and ``full_cell_v``), minus
the sag ``I * internal_resistance_ohm``. ``remaining_pct`` is the state of charge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from config import BatteryConfig

# Typical LiPo open-circuit voltage shape: state of charge -> fraction of (full - empty).
_SOC = np.array([0.0, 0.05, 0.10, 0.20, 0.30, 0.50, 0.70, 0.90, 1.00])
_SHAPE = np.array([0.0, 0.20, 0.33, 0.45, 0.52, 0.60, 0.71, 0.86, 1.00])


@dataclass(frozen=True)
class BatteryState:
    voltage_v: float
    current_a: float
    remaining_pct: float
    consumed_mah: float


def cell_open_circuit_v(cfg: BatteryConfig, soc: float) -> float:
    """Open-circuit voltage of one cell at state of charge ``soc`` in [0, 1]."""
    return cfg.empty_cell_v + float(np.interp(soc, _SOC, _SHAPE)) * (cfg.full_cell_v - cfg.empty_cell_v)


class Battery:
    """Coulomb-counting pack model (see module docstring)."""

    def __init__(self, cfg: BatteryConfig):
        self.cfg = cfg
        self.capacity_as = cfg.capacity_mah * 3.6  # ampere-seconds
        hover_total_a = self.capacity_as / cfg.hover_endurance_s
        self.hover_motor_a = max(hover_total_a - cfg.avionics_current_a, 0.0)
        self.charge_as = self.capacity_as * cfg.initial_pct / 100.0
        self.current_a = cfg.avionics_current_a

    @property
    def remaining_pct(self) -> float:
        return 100.0 * self.charge_as / self.capacity_as

    @property
    def voltage_v(self) -> float:
        soc = self.charge_as / self.capacity_as
        v = self.cfg.cells * cell_open_circuit_v(self.cfg, soc) - self.current_a * self.cfg.internal_resistance_ohm
        return max(v, 0.0)

    def update(self, dt_s: float, load: float) -> BatteryState:
        """Draw for ``dt_s`` seconds at ``load`` = thrust / hover thrust (0: motors off)."""
        if dt_s < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        self.current_a = self.cfg.avionics_current_a + self.hover_motor_a * max(load, 0.0) ** 1.5
        self.charge_as = max(self.charge_as - self.current_a * dt_s, 0.0)
        return self.state()

    def state(self) -> BatteryState:
        consumed = (self.capacity_as - self.charge_as) / 3.6
        return BatteryState(self.voltage_v, self.current_a, self.remaining_pct, consumed)
