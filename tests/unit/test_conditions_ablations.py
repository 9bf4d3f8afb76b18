"""The evaluation's conditions and ablations (app/evaluation/eval_variants.py): each changes what it says, only that."""

import dataclasses

import numpy as np
import pytest

from app.evaluation.eval_variants import ABLATIONS, CONDITIONS, NOMINAL, Variant, variant_named, variants
from config import load_sim_config
from control.geometry import PinholeCamera
from mission.plan import load_mission
from mission.wiring import ServoTuning


def test_the_issue_names_every_condition_and_ablation():
    assert {"nominal", "drift2x", "latency200", "focal5", "lowsun", "wind"} <= set(CONDITIONS)
    assert {"fusion-off", "paper-moments", "axis-alignment", "no-side-ibvs"} <= set(ABLATIONS)
    assert all(c.doc for c in CONDITIONS.values()) and all(a.doc for a in ABLATIONS.values())


def test_variants_are_each_condition_then_each_ablation_under_each_condition():
    names = [v.name for v in variants(["nominal", "wind"], ["no-side-ibvs"])]
    assert names == ["nominal", "wind", "nominal+no-side-ibvs", "wind+no-side-ibvs"]
    assert [v.name for v in variants()] == ["nominal"] and variants()[0].is_nominal
    assert variant_named("wind+no-side-ibvs").name == "wind+no-side-ibvs"
    with pytest.raises(ValueError, match=r"--condition: unknown 'windy' \(known: nominal, "):
        variants(["windy"])
    with pytest.raises(ValueError, match="--ablation: unknown 'no-fusion'"):
        variants(None, ["no-fusion"])
    with pytest.raises(ValueError, match="--ablation fusion-off: needs --perception cnn"):
        variants(None, ["fusion-off"], perception="oracle")


def test_nominal_changes_nothing():
    cfg, (_, mcfg) = load_sim_config(), load_mission()
    cam = PinholeCamera.from_config(cfg.camera)
    assert NOMINAL.sim(cfg) is cfg and NOMINAL.mission(mcfg) is mcfg and NOMINAL.mission_camera(cam) is cam
    assert NOMINAL.tuning() == ServoTuning() and NOMINAL.cnn("x") == "x"


def test_each_condition_changes_its_own_keys_only():
    cfg = load_sim_config()
    base = dataclasses.asdict(cfg)

    def changed(name):
        new = dataclasses.asdict(variant_named(name).sim(cfg))
        return {(g, k): new[g][k] for g in base for k in base[g] if new[g][k] != base[g][k]}

    assert changed("drift2x") == {("odometry", "position_drift_m_per_sqrt_s"): 2 * cfg.odometry.position_drift_m_per_sqrt_s,
                                  ("odometry", "yaw_drift_deg_per_sqrt_s"): 2 * cfg.odometry.yaw_drift_deg_per_sqrt_s}
    assert changed("latency200") == {("camera", "latency_s"): pytest.approx(cfg.camera.latency_s + 0.2)}
    assert changed("focal5") == {}  # the renderer's camera is unchanged ...
    cam = PinholeCamera.from_config(cfg.camera)
    believed = variant_named("focal5").mission_camera(cam)  # ... the mission believes a 5 % longer focal length
    assert believed.fx == pytest.approx(1.05 * cam.fx) and believed.fy == pytest.approx(1.05 * cam.fy)
    assert np.array_equal(believed.K[:, 2], cam.K[:, 2]) and cam.fx == cfg.camera.fx_px
    low = changed("lowsun")
    assert low[("world", "light_shadows")] is True and low[("world", "light_elevation_deg")] < 20
    assert low[("world", "light_diffuse")] < cfg.world.light_diffuse
    assert {g for g, _ in changed("wind")} == {"wind"} and changed("wind")[("wind", "speed_m_s")] > 0


def test_each_ablation_changes_the_method_part_it_names():
    _, mcfg = load_mission()
    assert variant_named("nominal+axis-alignment").mission(mcfg).induction.method == "axis"
    assert variant_named("nominal+no-side-ibvs").mission(mcfg).side_ibvs.enabled is False
    assert variant_named("nominal+no-side-ibvs").mission(mcfg).part_ibvs == mcfg.part_ibvs
    assert variant_named("nominal+paper-moments").tuning().moments_variant == "simplified"
    assert variant_named("nominal+normalised-moments").tuning().features == "normalised"

    @dataclasses.dataclass(frozen=True)
    class Cnn:
        fusion: bool | None = None

    assert Variant(CONDITIONS["wind"], ABLATIONS["fusion-off"]).cnn(Cnn()).fusion is False
