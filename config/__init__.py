"""Configuration: YAML files in this folder, loaded into frozen dataclasses.

``load_sim_config()`` gives the simulator's defaults from ``sim.yaml``;
``config_path("cars/sedan.yaml")`` finds a shipped file.
"""

from __future__ import annotations

from pathlib import Path

from .loader import ConfigError, bounded, from_dict, load_file, read_yaml, replace_from_dict
from .schema import (AutopilotConfig, BatteryConfig, CameraConfig, DroneConfig, ForwardRangefinderConfig,
                     MavlinkConfig, OdometryConfig, RangefinderConfig, SimConfig, VideoConfig, WindConfig,
                     WorldConfig)

CONFIG_DIR = Path(__file__).resolve().parent


def config_path(relative: str) -> Path:
    """Path of a file shipped in the config folder."""
    return CONFIG_DIR / relative


def load_sim_config(path: str | Path | None = None) -> SimConfig:
    """The simulator configuration from ``path`` (default: the shipped ``sim.yaml``)."""
    return load_file(SimConfig, config_path("sim.yaml") if path is None else path)


__all__ = [
    "AutopilotConfig", "BatteryConfig", "CONFIG_DIR", "CameraConfig", "ConfigError", "DroneConfig",
    "ForwardRangefinderConfig", "MavlinkConfig", "OdometryConfig", "RangefinderConfig", "SimConfig", "VideoConfig",
    "WindConfig", "WorldConfig", "bounded",
    "config_path", "from_dict", "load_file", "load_sim_config", "read_yaml", "replace_from_dict",
]
