"""The evaluation's conditions and ablations: named, documented changes to a lockstep flight.

A **condition** perturbs the world or what the mission believes about it (``mavinspect eval
--condition NAME``); an **ablation** removes or swaps one part of the method (``--ablation NAME``),
so the paper's questions (what fusion, the moment features, the alignment and the IBVS refinement
each buy; how the method degrades) are answered side by side. A :class:`Variant` is one condition
with at most one ablation; :func:`variants` crosses them: every condition alone, and each ablation
under each condition.

Each change is applied at one place of ``app.drivers.lockstep.run_lockstep``: the simulator's
configuration (:meth:`Variant.sim`), the mission's (:meth:`Variant.mission`), the camera the
mission believes in (:meth:`Variant.mission_camera`), the servo laws' tuning
(:meth:`Variant.tuning`) or the CNN options (:meth:`Variant.cnn`). Nothing else differs, so a
variant's figures differ from nominal's only by what its description says.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

from config import SimConfig, replace_from_dict
from control.geometry import PinholeCamera
from mission.wiring import ServoTuning


@dataclass(frozen=True)
class Condition:
    name: str
    doc: str
    sim_overrides: Callable[[SimConfig], dict] = lambda cfg: {}
    focal_scale: float = 1.0  # the mission's fx, fy over the camera's


@dataclass(frozen=True)
class Ablation:
    name: str
    doc: str
    mission_overrides: dict = field(default_factory=dict)
    tuning: dict = field(default_factory=dict)
    fusion: bool | None = None  # CNN fusion forced on/off; None: as configured
    needs_cnn: bool = False
    # (plan, mission config) -> why this ablation changes nothing for that mission, or None
    inert: Callable[[object, object], str | None] = lambda plan, mcfg: None


def _no_side_targets(plan, mcfg) -> str | None:
    if not mcfg.side_ibvs.enabled or not any(s.car_mask_target is not None for s in plan.sides):
        return ("the mission gives no side a car_mask_target (or side_ibvs is disabled), so its nominal flight "
                "has no side IBVS either: this ablation flies the same as without it")
    return None


def _drift2x(cfg: SimConfig) -> dict:
    o = cfg.odometry
    return {"odometry": {"position_drift_m_per_sqrt_s": 2 * o.position_drift_m_per_sqrt_s,
                         "yaw_drift_deg_per_sqrt_s": 2 * o.yaw_drift_deg_per_sqrt_s}}


CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition("nominal", "the shipped simulator and mission configuration, unchanged"),
    Condition("drift2x", "odometry drifts twice as fast: the random walks of position and yaw at 2x their "
                         "intensity (sim.yaml odometry position_drift_m_per_sqrt_s, yaw_drift_deg_per_sqrt_s)",
              _drift2x),
    Condition("latency200", "every camera frame reaches the app 200 ms later than nominal (camera.latency_s "
                            "+ 0.2 s); the perception's own latency comes on top",
              lambda cfg: {"camera": {"latency_s": cfg.camera.latency_s + 0.2}}),
    Condition("focal5", "the mission's intrinsics are 5 % off the camera's: it believes fx and fy 5 % longer "
                        "than the rendered images have (a calibration error); the renderer is unchanged",
              focal_scale=1.05),
    Condition("lowsun", "a low sun in dim light: the sun 12 deg above the horizon from the west-south-west "
                        "(azimuth 250 deg), diffuse 0.55 (0.65), sky ambient 0.25 (0.45), camera fill 0.08 "
                        "(0.15), and the sun casts shadows (long ones, across the car and the ground)",
              lambda cfg: {"world": {"light_elevation_deg": 12.0, "light_azimuth_deg": 250.0,
                                     "light_diffuse": 0.55, "light_ambient": 0.25, "light_headlight": 0.08,
                                     "light_shadows": True}}),
    Condition("wind", "a steady 3 m/s wind toward the north-east (45 deg) with horizontal gusts of 1 m/s "
                      "standard deviation and a 3 s correlation time (sitl/physics/wind.py): on every side the drone "
                      "inspects, part of the time the wind pushes it toward the car",
              lambda cfg: {"wind": {"speed_m_s": 3.0, "toward_deg": 45.0, "gust_std_m_s": 1.0,
                                    "gust_time_s": 3.0}}),
)}

ABLATIONS: dict[str, Ablation] = {a.name: a for a in (
    Ablation("fusion-off", "no multiview Bayesian fusion of the part probabilities (the paper's table 6, "
                           "first row); CNN perception only", fusion=False, needs_cnn=True),
    Ablation("paper-moments", "Part- and side-IBVS with the interaction matrix of eq. 13 as the paper prints it "
                              "(a point's rows at the centroid, area row 2a/Z) instead of Chaumette's moments "
                              "matrix for a planar region", tuning={"moments_variant": "simplified"}),
    Ablation("normalised-moments", "Part- and side-IBVS on Tahri & Chaumette's decoupled normalised features "
                                   "[x_n, y_n, a_n] instead of the centroid and area",
             tuning={"features": "normalised"}),
    Ablation("axis-alignment", "pose induction by the paper's rule-based axis protocol (one keypoint the "
                               "origin, keypoint pairs the axes) instead of the gravity-constrained "
                               "similarity fit over all keypoints",
             mission_overrides={"induction": {"method": "axis"}}),
    Ablation("no-side-ibvs", "no IBVS refinement on the whole car's mask at each side's vantage "
                             "(sec. 6.1): PBVS on drifting odometry alone brings the drone there",
             mission_overrides={"side_ibvs": {"enabled": False}}, inert=_no_side_targets),
)}


@dataclass(frozen=True)
class Variant:
    """One condition, with at most one ablation: what one group of the evaluation's runs flies."""

    condition: Condition
    ablation: Ablation | None = None

    @property
    def name(self) -> str:
        return self.condition.name + (f"+{self.ablation.name}" if self.ablation else "")

    @property
    def is_nominal(self) -> bool:
        return self.condition.name == "nominal" and self.ablation is None

    def sim(self, cfg: SimConfig) -> SimConfig:
        over = self.condition.sim_overrides(cfg)
        return replace_from_dict(cfg, over, source=f"--condition {self.condition.name}") if over else cfg

    def mission(self, mcfg):
        if self.ablation is None or not self.ablation.mission_overrides:
            return mcfg
        return replace_from_dict(mcfg, self.ablation.mission_overrides, source=f"--ablation {self.ablation.name}")

    def mission_camera(self, camera: PinholeCamera) -> PinholeCamera:
        s = self.condition.focal_scale
        if s == 1.0:
            return camera
        K = camera.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        return dataclasses.replace(camera, K=K)

    def tuning(self) -> ServoTuning:
        return ServoTuning(**self.ablation.tuning) if self.ablation and self.ablation.tuning else ServoTuning()

    def cnn(self, cnn):
        if self.ablation is None or self.ablation.fusion is None or cnn is None:
            return cnn
        return dataclasses.replace(cnn, fusion=self.ablation.fusion)

    def describe(self) -> dict:
        return {"name": self.name, "condition": self.condition.name, "condition_doc": self.condition.doc,
                "ablation": self.ablation.name if self.ablation else None,
                "ablation_doc": self.ablation.doc if self.ablation else None}


NOMINAL = Variant(CONDITIONS["nominal"])


def variant_named(name: str) -> Variant:
    """``CONDITION`` or ``CONDITION+ABLATION`` (as :attr:`Variant.name` writes it)."""
    cond, _, abl = name.partition("+")
    check_names([cond], [abl] if abl else [])
    return Variant(CONDITIONS[cond], ABLATIONS[abl] if abl else None)


def check_names(conditions, ablations) -> None:
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"--condition: unknown {c!r} (known: {', '.join(CONDITIONS)})")
    for a in ablations:
        if a not in ABLATIONS:
            raise ValueError(f"--ablation: unknown {a!r} (known: {', '.join(ABLATIONS)})")


def variants(conditions=None, ablations=None, perception: str = "oracle") -> list[Variant]:
    """Every condition alone (default: nominal), then each ablation under each condition; in that order."""
    conditions = list(dict.fromkeys(conditions or ["nominal"]))
    ablations = list(dict.fromkeys(ablations or []))
    check_names(conditions, ablations)
    for a in ablations:
        if ABLATIONS[a].needs_cnn and perception != "cnn":
            raise ValueError(f"--ablation {a}: needs --perception cnn ({ABLATIONS[a].doc})")
    out = [Variant(CONDITIONS[c]) for c in conditions]
    out += [Variant(CONDITIONS[c], ABLATIONS[a]) for a in ablations for c in conditions]
    return out


def inert_ablations(names, plan, mcfg) -> dict[str, str]:
    """The ablations among ``names`` that change nothing for this mission, with why."""
    return {a: why for a in dict.fromkeys(names or []) if (why := ABLATIONS[a].inert(plan, mcfg))}


def help_text() -> tuple[str, str]:
    """(conditions, ablations) for ``--help``: each name with its description (``%`` escaped for argparse)."""
    return ("; ".join(f"{c.name}: {c.doc}" for c in CONDITIONS.values()).replace("%", "%%"),
            "; ".join(f"{a.name}: {a.doc}" for a in ABLATIONS.values()).replace("%", "%%"))
