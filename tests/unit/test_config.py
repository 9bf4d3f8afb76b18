"""Config files load into typed dataclasses; every mistake names the file and the key."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from config import ConfigError, SimConfig, bounded, config_path, from_dict, load_file, load_sim_config
from config.loader import replace_from_dict


def test_shipped_sim_yaml_matches_the_schema_defaults():
    assert load_sim_config() == SimConfig()


def write(tmp_path, text, name="sim.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key, words", [
    ("camera:\n  widht_px: 640\n", "camera.widht_px", "unknown key"),
    ("camera:\n  width_px: 640.5\n", "camera.width_px", "expected an integer"),
    ("camera:\n  width_px: true\n", "camera.width_px", "expected an integer"),
    ("camera:\n  fx_px: fast\n", "camera.fx_px", "expected a number"),
    ("camera:\n  width_px: 2\n", "camera.width_px", "must be >= 16"),
    ("camera:\n  mount: glued\n", "camera.mount", "must be one of"),
    ("camera:\n  position_body_m: [0, 0]\n", "camera.position_body_m", "expected 3 items"),
    ("world:\n  ground_texture: 1\n", "world.ground_texture", "true or false"),
    ("camera: 5\n", "camera", "expected a mapping"),
    ("drone:\n  max_tilt_deg: .nan\n", "drone.max_tilt_deg", "finite"),
    ("battery:\n  empty_cell_v: 4.3\n", "battery", "empty_cell_v"),
    ("world:\n  control_dt_s: 0.003\n", "world", "whole number"),
])
def test_bad_values_name_file_and_key(tmp_path, text, key, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_sim_config(path)
    msg = str(err.value)
    assert msg.startswith(str(path)), msg
    assert f": {key}:" in msg or f": {key}: " in msg, msg
    assert words in msg, msg
    assert err.value.key == key


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_sim_config(tmp_path / "nope.yaml")
    path = write(tmp_path, "camera: [1, 2\n")
    with pytest.raises(ConfigError, match=r"malformed YAML \(line"):
        load_sim_config(path)


def test_partial_file_keeps_defaults_and_overrides_merge(tmp_path):
    cfg = load_sim_config(write(tmp_path, "camera:\n  tilt_deg: 25\n"))
    assert cfg.camera.tilt_deg == 25.0 and isinstance(cfg.camera.tilt_deg, float)
    assert cfg.camera.width_px == 640
    cfg2 = replace_from_dict(cfg, {"drone": {"mass_kg": 2.0}})
    assert cfg2.drone.mass_kg == 2.0 and cfg2.camera.tilt_deg == 25.0
    with pytest.raises(ConfigError, match="drone.mass_kg"):
        replace_from_dict(cfg, {"drone": {"mass_kg": -1}})


@dataclass(frozen=True)
class _Inner:
    a_m: float = bounded(1.0, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class _Outer:
    name: str
    inner: _Inner = field(default_factory=_Inner)
    maybe: int | None = None
    kind: Literal["x", "y"] = "x"
    sizes: tuple[float, ...] = ()


def test_generic_loader_required_optional_open_bounds():
    with pytest.raises(ConfigError, match="name: missing required key"):
        from_dict(_Outer, {}, source="f.yaml")
    with pytest.raises(ConfigError, match=r"inner.a_m: must be > 0"):
        from_dict(_Outer, {"name": "n", "inner": {"a_m": 0}}, source="f.yaml")
    with pytest.raises(ConfigError, match=r"sizes\[1\]: expected a number"):
        from_dict(_Outer, {"name": "n", "sizes": [1, "x"]}, source="f.yaml")
    o = from_dict(_Outer, {"name": "n", "maybe": None, "sizes": [1, 2.5]}, source="f.yaml")
    assert o.maybe is None and o.sizes == (1.0, 2.5)
    with pytest.raises(ConfigError, match="maybe: expected"):
        from_dict(_Outer, {"name": "n", "maybe": "three"}, source="f.yaml")


def test_config_files_are_frozen():
    cfg = load_file(SimConfig, config_path("sim.yaml"))
    with pytest.raises(AttributeError):
        cfg.camera.width_px = 10


FLY_CONFIGS = sorted(config_path("fly").glob("*.yaml"))


def test_there_are_fly_configs_to_load():
    assert {"px4_sitl.yaml", "ardupilot_sitl.yaml"} <= {p.name for p in FLY_CONFIGS}, FLY_CONFIGS


@pytest.mark.parametrize("path", FLY_CONFIGS, ids=lambda p: p.name)
def test_every_fly_config_loads_as_mavinspect_fly_loads_it(path):
    from app.cli.mission_cmd import FlyConfig, load_fly_config
    from config import read_yaml

    cfg = load_fly_config(path)
    assert isinstance(cfg, FlyConfig)
    raw = read_yaml(path) or {}
    for section, values in raw.items():  # every key given is what the loaded config holds
        if isinstance(values, dict):
            for key, value in values.items():
                got = getattr(getattr(cfg, section), key)
                assert got == (tuple(value) if isinstance(value, list) else value), (section, key, got)
        else:
            assert getattr(cfg, section) == (tuple(values) if isinstance(values, list) else values), section


@pytest.mark.parametrize("name", ["px4_sitl.yaml", "ardupilot_sitl.yaml"])
def test_the_sitl_fly_configs_carry_the_simulators_margins(name):
    from app.drivers.lockstep import default_safety
    from app.cli.mission_cmd import load_fly_config

    cfg = load_fly_config(config_path(f"fly/{name}"))
    sim = load_sim_config()
    cnn = default_safety(sim, "cnn")  # what the simulator's CNN flights keep
    assert (cfg.safety.min_clearance_m, cfg.safety.drone_radius_m, cfg.safety.min_height_m) == \
        (cnn.min_clearance_m, cnn.drone_radius_m, cnn.min_height_m) == (0.25, 0.3, 0.05)
    assert cfg.camera == sim.camera  # what `sim follow` renders with (config/sim.yaml)
