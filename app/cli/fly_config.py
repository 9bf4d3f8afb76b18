"""``mavinspect fly --config FILE``: the fly config, its defaults, and what makes ``mavinspect fly`` refuse it.

Two steps, so that a template is a valid file that still cannot fly:

- :func:`load_fly_config` checks the file against the schema (every key known, typed, in range; a
  mistake names the file and the key, as every config here). Keys left out keep ``FlyConfig()``'s
  values key by key: a partial ``safety:`` keeps the fly defaults' other margins (the simulator's
  measured CNN margins, app/sim/safety_margins.py), never ``SafetyConfig()``'s schema defaults (1.0 m from
  a drone of radius 0, where no headlight or mirror can be reached).
- :func:`check_flyable` is what ``mavinspect fly`` runs before it connects or starts anything; each
  refusal is one line naming the file and the key:
  * ``must_set`` still lists a key: a template's placeholder nobody has set yet (config/fly/
    real_drone_template.yaml lists the keys a real drone must set; remove each once it is set);
  * ``camera.calibration_file`` is given but does not exist or does not parse (a relative path counts
    from the current directory, as ``--config`` itself);
  * the safety margin cannot be met (:func:`closest_planned_approach`);
  * the mission's take-off altitude lies outside the safety filter's altitude band.

"Cannot be met": every planned part's Part-IBVS stops its camera no closer than the part's depth
floor (the part's ``min_depth_m``, else ``part_ibvs.min_depth_m``; mission/plan.py) from the part's
keypoint, the drone's centre then ``floor + camera.position_body_m[0]`` (the camera's lead) from it.
The safety filter keeps the centre ``drone_radius_m + min_clearance_m`` from the hull estimate, on which
the keypoints lie. When that exceeds the DEEPEST planned floor's distance, the filter, not the plan,
ends the approach to every part: refused. Between the shallowest and the deepest floor it ends only
the shallower parts' approaches early, which the simulator's flights show still capture them (the CNN
margins, 0.55 m, against the headlights' 0.47 m and the mirrors' 0.57 m). A mission with a planned
part without a floor (0), or without Part-IBVS, plans no closest approach: nothing to check.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from config import CameraConfig, ConfigError, from_dict, read_yaml
from config.loader import bounded, replace_from_dict
from control.safety import SafetyConfig

from app.drivers.runner_config import RunnerConfig
from app.sim.safety_margins import fly_default_safety

DEFAULTS_SOURCE = "mavinspect fly's defaults (no --config)"  # what errors name when no file was given


@dataclass(frozen=True)
class FlyAbort:
    """The mission's abort thresholds for this drone; None keeps the mission file's (``abort:`` there)."""

    low_battery_pct: float | None = bounded(None, lo=0.0, hi=100.0)  # battery below this: hold, then land
    link_lost_s: float | None = bounded(None, lo=0.0, lo_open=True, hi=60.0)  # no telemetry this long: abort


@dataclass(frozen=True)
class FlyConfig:
    """``mavinspect fly --config FILE``: the drone's camera, the mission file, the safety limits, the runner,
    the abort thresholds, and the keys a template still asks its user to set."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    mission_file: str | None = None
    safety: SafetyConfig = field(default_factory=fly_default_safety)
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    abort: FlyAbort = field(default_factory=FlyAbort)
    # Dotted keys (``camera.tilt_deg``) whose values are still placeholders: ``mavinspect fly`` refuses
    # to start while any is listed.
    must_set: tuple[str, ...] = ()


def load_fly_config(path) -> FlyConfig:
    """The fly config in ``path`` (None: the defaults), checked against the schema only."""
    if path is None:
        return FlyConfig()
    raw = read_yaml(path)
    raw = {} if raw is None else raw
    source = str(path)
    if not isinstance(raw, dict):
        return from_dict(FlyConfig, raw, source=source)  # the loader's "expected a mapping" error
    cfg = replace_from_dict(FlyConfig(), raw, source=source)  # merged onto the fly defaults, key by key
    for i, key in enumerate(cfg.must_set):
        if not _has_key(cfg, key):
            raise ConfigError(source, f"must_set[{i}]", f"unknown key {key!r} (a dotted key of this file, "
                              "e.g. camera.tilt_deg)")
    return cfg


def _has_key(cfg, dotted: str) -> bool:
    obj = cfg
    for name in dotted.split("."):
        if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)}:
            return False
        obj = getattr(obj, name)
    return True


def mission_config_for(cfg: FlyConfig, mission_cfg):
    """The mission's config with this drone's abort thresholds (those the fly config gives)."""
    given = {k: v for k, v in dataclasses.asdict(cfg.abort).items() if v is not None}
    if not given:
        return mission_cfg
    return dataclasses.replace(mission_cfg, abort=dataclasses.replace(mission_cfg.abort, **given))


def closest_planned_approach(plan, mission_cfg, camera: CameraConfig) -> tuple[float, str, float] | None:
    """(metres from the drone's centre to the part's keypoint, the part, its depth floor) at the deepest
    depth floor of the planned parts; None when the mission plans no closest approach (module docstring)."""
    if not mission_cfg.part_ibvs.enabled:
        return None
    deepest = None
    for side in plan.sides:
        for part in side.parts:
            floor = part.servo(mission_cfg.part_ibvs).min_depth_m
            if floor <= 0.0:
                return None
            if deepest is None or floor > deepest[1]:
                deepest = (part.name, floor)
    if deepest is None:
        return None
    name, floor = deepest
    return floor + float(camera.position_body_m[0]), name, floor


def check_flyable(cfg: FlyConfig, source: str, plan, mission_cfg) -> None:
    """Raise ConfigError (file and key) when ``mavinspect fly`` must not start with ``cfg`` (module docstring)."""
    if cfg.must_set:
        key = cfg.must_set[0]
        raise ConfigError(source, key, f"still a placeholder (listed in must_set): set it for your drone, then "
                          f"remove it from must_set ({len(cfg.must_set)} key(s) left: {', '.join(cfg.must_set)})")
    calib = cfg.camera.calibration_file
    if calib:
        if not Path(calib).is_file():
            raise ConfigError(source, "camera.calibration_file", f"file not found: {calib} (an OpenCV calibration "
                              "YAML of this camera: camera_matrix, distortion_coefficients, image_width, image_height)")
        from control.geometry import PinholeCamera

        try:
            PinholeCamera.from_opencv_yaml(calib)
        except (ConfigError, ValueError) as exc:
            raise ConfigError(source, "camera.calibration_file", f"cannot read it: {exc}") from None
    s = cfg.safety
    approach = closest_planned_approach(plan, mission_cfg, cfg.camera)
    keep_m = s.drone_radius_m + s.min_clearance_m
    if approach is not None and keep_m > approach[0] + 1e-9:
        reach, part, floor = approach
        raise ConfigError(source, "safety.min_clearance_m", (
            f"the margin cannot be met: drone_radius_m {s.drone_radius_m:g} + min_clearance_m {s.min_clearance_m:g} "
            f"keeps the drone's centre {keep_m:.2f} m off the hull, but the mission's closest planned approach is "
            f"{reach:.2f} m ({part}'s depth floor {floor:g} m + the camera's {reach - floor:.2f} m lead): no part "
            f"could reach its floor; lower the margins or deepen the mission's min_depth_m (mission_file)"))
    altitude = mission_cfg.takeoff.altitude_m
    if not s.min_height_m < altitude < s.max_height_m:
        key = "safety.max_height_m" if altitude >= s.max_height_m else "safety.min_height_m"
        raise ConfigError(source, key, f"the mission's take-off altitude {altitude:g} m lies outside the altitude "
                          f"band [{s.min_height_m:g}, {s.max_height_m:g}] m")
