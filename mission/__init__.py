"""The inspection mission as a pure, data-driven state machine (no I/O, no clock, no network).

``load_mission()`` reads ``config/missions/car_inspection.yaml``;
``Mission(plan, cfg, camera, controllers).step(Observation) -> MissionOutput``;
``controllers_from_control`` (mission/wiring.py) binds the control laws.
"""

from .controllers import Controllers
from .machine import Mission
from .observation import Action, MissionEvent, MissionOutput, Observation, VehicleStatus
from .plan import MissionConfig, MissionPlan, load_mission

__all__ = ["Action", "Controllers", "Mission", "MissionConfig", "MissionEvent", "MissionOutput",
           "MissionPlan", "Observation", "VehicleStatus", "load_mission"]
