"""The simulator's measured safety margins, in one place: the lockstep evaluation's and ``mavinspect fly``'s.

Why these values: docs/decisions.md "Simulated safety margins". The drone is a collision sphere
(``drone_radius_m``: the simulated drone's, ``config.DroneConfig.radius_m`` 0.3 m, props included);
the filter keeps it ``min_clearance_m`` off the mission's hull estimate (control/safety.py).

Invariant: ``app.drivers.lockstep.default_safety(sim_cfg, perception)`` is exactly
``simulated_safety(sim_cfg.drone.radius_m, perception)``, and ``mavinspect fly``'s default safety
(app/cli/fly_config.py) is ``simulated_safety(DroneConfig().radius_m, "cnn")`` (a real drone flies the CNN):
what the evaluation measured is what a fly config starts from. ``SafetyConfig()``'s own defaults
(1.0 m from a drone of radius 0) are the schema's and are not used by either.
"""

from __future__ import annotations

from config import DroneConfig
from control.safety import SafetyConfig

# The drone's sphere is kept this far from the hull estimate with the oracle's keypoints,
SPHERE_CLEARANCE_M = 0.05
# and this far when the CNN's keypoints built the estimate (it errs more near small parts);
CNN_SPHERE_CLEARANCE_M = 0.25
# the altitude band's floor, above home (the drone's resting position, its centre 0.3 m up).
MIN_HEIGHT_ABOVE_HOME_M = 0.05


def simulated_safety(drone_radius_m: float, perception: str = "oracle") -> SafetyConfig:
    """The simulator's measured margins for a drone of ``drone_radius_m``; wider with the CNN."""
    clearance = CNN_SPHERE_CLEARANCE_M if perception == "cnn" else SPHERE_CLEARANCE_M
    return SafetyConfig(min_clearance_m=clearance, drone_radius_m=drone_radius_m,
                        min_height_m=MIN_HEIGHT_ABOVE_HOME_M)


def fly_default_safety() -> SafetyConfig:
    """``mavinspect fly``'s safety when a fly config gives none: the CNN's margins for the simulated drone."""
    return simulated_safety(DroneConfig().radius_m, "cnn")
