"""The inspection mission as data: which sides and parts, and how each state behaves.

``config/missions/car_inspection.yaml`` holds the car category's mission;
:func:`load_mission` reads it into a frozen :class:`MissionPlan` (what to
inspect: category, template, sides in ring order, parts with their desired
area) and :class:`MissionConfig` (how: per-state timeouts, convergence
thresholds, stereo baselines, speeds, landing). Another object category is
inspected by swapping the file, not the code. Every error names the file and
the key, as the rest of ``config/``.

The ring order is the paper's side adjacency (sec. 4, 6): each side is next to
the one after it and the last is next to the first, so the mission only ever
flies between neighbours, through a corner waypoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from config import ConfigError, bounded, config_path, from_dict, read_yaml
from config.category import Category, load_category
from control.template_library import template_path

DEFAULT_MISSION = "missions/car_inspection.yaml"


# --- what to inspect -----------------------------------------------------------------------


@dataclass(frozen=True)
class MaskTarget:
    """Desired moments of a mask: centroid in normalised image coordinates and area in % of image."""

    x_g: float = 0.0
    y_g: float = 0.0
    area_pct: float = bounded(10.0, lo=0.0, lo_open=True, hi=100.0)


@dataclass(frozen=True)
class PartSpec:
    """A part instance to photograph and the area (% of image) it should fill (sec. 7.2)."""

    name: str
    area_pct: float = bounded(lo=0.0, lo_open=True, hi=100.0)
    # This part's depth floor in Part-IBVS, instead of part_ibvs.min_depth_m (None: that one). The
    # floor stops the camera at a depth of the part's keypoint; a mirror's keypoint is its housing's
    # centre, and a 0.19 m-wide housing left a CNN flight's drone 0.006 m from it at 0.35 m.
    min_depth_m: float | None = bounded(None, lo=0.0, hi=20.0)

    def servo(self, c: ImageServoConfig) -> ImageServoConfig:
        """``c`` (Part-IBVS's config) with this part's own depth floor, if it has one."""
        return c if self.min_depth_m is None else replace(c, min_depth_m=self.min_depth_m)


@dataclass(frozen=True)
class SideSpec:
    """One side of the object: parts of the default plan, parts that may be asked instead."""

    name: str
    parts: tuple[PartSpec, ...] = ()
    available: tuple[PartSpec, ...] = ()
    # Desired whole-object mask moments at this side's vantage (SIDE_IBVS, sec. 6.1); none: skip.
    car_mask_target: MaskTarget | None = None


@dataclass(frozen=True)
class MissionPlan:
    """Category, template and sides in ring order (sides[i] is adjacent to sides[i +- 1])."""

    category_file: str
    template_file: str
    sides: tuple[SideSpec, ...]
    category: Category | None = field(default=None, compare=False)

    @property
    def side_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sides)

    def side(self, name: str) -> SideSpec:
        return self.sides[self.side_names.index(name)]

    def neighbours(self, name: str) -> tuple[str, str]:
        i, n = self.side_names.index(name), len(self.sides)
        return self.sides[(i - 1) % n].name, self.sides[(i + 1) % n].name


# --- how to fly it -------------------------------------------------------------------------


@dataclass(frozen=True)
class TakeoffConfig:
    altitude_m: float = bounded(2.5, lo=0.3, hi=100.0)
    altitude_tol_m: float = bounded(0.3, lo=0.01)
    timeout_s: float = bounded(40.0, lo=0.1)


@dataclass(frozen=True)
class OffboardConfig:
    timeout_s: float = bounded(5.0, lo=0.1)


@dataclass(frozen=True)
class StereoConfig:
    """Sec. 5.3: a sideways move by a baseline, orthogonal to the optical axis; retries use the next."""

    baselines_m: tuple[float, ...] = (0.6, 1.0, 0.4)
    speed_m_s: float = bounded(0.3, lo=0.01, hi=5.0)
    baseline_tol_m: float = bounded(0.05, lo=0.0)
    settle_s: float = bounded(0.8, lo=0.0)
    min_conf: float = bounded(0.5, lo=0.0, hi=1.0)
    min_keypoints: int = bounded(4, lo=2)
    # View b is the first settled frame with min_keypoints in common with view a, looked for this
    # long (0: the first settled frame only). A CNN seeing a car side-on can flicker between the left
    # and right labelling (wheel_rf/rb in one frame, wheel_lf/lb seconds later), and one flipped frame
    # fails the baseline.
    view_b_wait_s: float = bounded(0.0, lo=0.0, hi=30.0)
    timeout_s: float = bounded(30.0, lo=0.1)

    def __post_init__(self):
        if not self.baselines_m or min(self.baselines_m) <= 0.0:
            raise ValueError("baselines_m must list at least one positive baseline")


@dataclass(frozen=True)
class InductionConfig:
    method: Literal["similarity", "axis"] = "similarity"
    min_points: int = bounded(3, lo=2)
    max_reprojection_px: float = bounded(4.0, lo=0.0, lo_open=True)
    max_residual_m: float = bounded(0.3, lo=0.0, lo_open=True)
    # A fit's inliers must lie this far apart horizontally (0: no check). The car's yaw is pinned by the
    # horizontal vectors between them, and an inlier may sit RANSAC's 0.3 m threshold off: 1 m keeps the
    # yaw within ~17 deg where 0.35 m allows 40. Measured: of 2302 (re-)inductions in CNN evaluations,
    # one car's (a random sports car's mirror_r and wheel_rf, 0.35 m apart) were the only ones under
    # 1.3 m; that first induction turned the car 156 deg and lost its whole right side.
    min_span_m: float = bounded(1.0, lo=0.0)
    # Re-induce as more keypoints are triangulated in flight (optional, sec. 5.3's partial model).
    reestimate: bool = False
    reestimate_min_baseline_m: float = bounded(0.5, lo=0.01)
    # ... and with rays at least this far apart at the point (0: no check).
    reestimate_min_parallax_deg: float = bounded(0.0, lo=0.0, hi=90.0)
    # Every refine_every_s, re-triangulate each keypoint from all its sightings (mission/reestimate.py;
    # 0: a keypoint keeps its first triangulation). A sighting is kept when the camera moved
    # refine_spacing_m from every kept one (at most refine_max_views per keypoint, newest kept);
    # a point is replaced when its quality (widest parallax x sqrt(views / 2)) grows refine_gain-fold.
    refine_every_s: float = bounded(0.0, lo=0.0)
    refine_min_views: int = bounded(3, lo=2)
    refine_spacing_m: float = bounded(0.15, lo=0.0)
    refine_max_views: int = bounded(60, lo=2)
    refine_gain: float = bounded(1.2, lo=1.0)
    # The similarity fit weights a point by min(1, (quality / weight_parallax_deg)^2), depth's
    # inverse variance (0: equal weights).
    weight_parallax_deg: float = bounded(0.0, lo=0.0)
    # Guards against mislabelled far-side keypoints (mission/induction_guard.py): hide_far_side drops
    # sightings of the far side's keypoints taken from beside the car; a re-induction turning the car
    # more than max_yaw_jump_deg or moving it more than max_shift_m is refused until proposed for
    # jump_confirm_s running (max_yaw_jump_deg 0: no check).
    hide_far_side: bool = True
    max_yaw_jump_deg: float = bounded(30.0, lo=0.0, hi=180.0)
    max_shift_m: float = bounded(1.0, lo=0.0, lo_open=True)
    jump_confirm_s: float = bounded(2.0, lo=0.0)
    # The hull's faces follow their reconstructed keypoints (mission/controllers.py
    # face_corrected_hull_world), each half-axis stretched by a ratio within these bounds. Measured
    # (oracle, `--random-cars 48 --seed 1000` car 2, a 2.6 m van): the fit kept its windshield corners,
    # the template's front face came 1.4 m ahead of the headlights, the 0.7 floor moved it 0.93 m back
    # and Part-IBVS stopped at the hull 0.5 m short of both headlights (6/8); with (0.5, 1.6): 8/8, 0
    # collisions, clearance 0.30 m, but from another start vans 2, 7 and 14 unchanged: not the default.
    face_stretch: tuple[float, float] = (0.7, 1.4)
    # The template cars the similarity fit tries (config/templates/NAME.yaml), the best explaining the
    # keypoints kept (control/template_library.py); one name: that template alone.
    templates: tuple[str, ...] = ("car_template",)

    def __post_init__(self):
        if not self.templates:
            raise ValueError("templates must name at least one template (config/templates/NAME.yaml)")
        for name in self.templates:
            if not template_path(name).is_file():
                known = sorted(p.stem for p in template_path(name).parent.glob("*.yaml"))
                raise ValueError(f"templates: no config/templates/{name}.yaml (known: {', '.join(known)})")
        lo, hi = self.face_stretch
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"face_stretch must be (lo, hi) with 0 < lo <= 1 <= hi, got {list(self.face_stretch)}")


@dataclass(frozen=True)
class PbvsConfig:
    position_tol_m: float = bounded(0.25, lo=0.01)
    yaw_tol_deg: float = bounded(8.0, lo=0.1, hi=180.0)
    waypoint_tol_m: float = bounded(0.5, lo=0.01)
    converged_frames: int = bounded(5, lo=1)
    ellipse_margin_m: float = bounded(2.0, lo=0.0)
    timeout_s: float = bounded(60.0, lo=0.1)


@dataclass(frozen=True)
class ImageServoConfig:
    """Converged when the centroid is within ``centroid_tol_pct`` of the half-image and |A-A*| < tol A*."""

    enabled: bool = True
    centroid_tol_pct: float = bounded(5.0, lo=0.0, lo_open=True, hi=100.0)
    area_tol_pct: float = bounded(10.0, lo=0.0, lo_open=True, hi=100.0)
    converged_frames: int = bounded(5, lo=1)
    min_mask_px: int = bounded(20, lo=1)
    timeout_s: float = bounded(40.0, lo=0.1)
    # Approach speed cap, 1/s: |v| <= max(min_speed, gain * Z (1 - sqrt(A / A*))), the distance
    # left to the depth where the area is A* (Z the reconstruction's depth). 0 disables it.
    approach_gain_per_s: float = bounded(0.0, lo=0.0, hi=100.0)
    approach_min_speed_m_s: float = bounded(0.1, lo=0.0, hi=10.0)
    # After this long in the state (None: never) the area band widens to relaxed_area_tol_pct:
    # a capture a little off its area beats a skipped part (the hull estimate may block the
    # last decimetres).
    relax_after_s: float | None = None
    relaxed_area_tol_pct: float = bounded(15.0, lo=0.0, lo_open=True, hi=100.0)
    # No approach along the optical axis closer than this depth of the target (the reconstruction's;
    # 0: off). A CNN that under-segments a part never reaches A*, and chasing that area drives the
    # drone into the part (in CNN flights, into a mirror). Oracle captures are taken >= ~0.45 m from
    # a mirror's keypoint.
    min_depth_m: float = bounded(0.0, lo=0.0, hi=20.0)
    # Integral action (control/servo_task.py ServoIntegral): the law's command integrated at this rate
    # (1/s; 0: off) and added, each axis's sum at most integral_max_m_s. It takes up a slowly varying
    # velocity disturbance (wind, an autopilot's velocity estimate off the truth) that a proportional
    # law leaves as a standing image error.
    integral_gain_per_s: float = bounded(0.0, lo=0.0, hi=10.0)
    integral_max_m_s: float = bounded(0.2, lo=0.0, hi=5.0)


@dataclass(frozen=True)
class KeypointGuideConfig:
    """Part-IBVS toward the part's keypoint while its mask is missing (mission/keypoint_guide.py)."""

    enabled: bool = False
    min_conf: float = bounded(0.5, lo=0.0, hi=1.0)  # keypoint confidence needed to follow it
    standoff_m: float = bounded(1.2, lo=0.2, hi=20.0)  # depth of the part where the guide stops
    standoff_tol_m: float = bounded(0.1, lo=0.0, hi=5.0)
    # Translational speed cap while guided: the depth is the reconstruction's alone (no mask area to
    # brake on), and at 0.6-0.8 m/s a coupe flight coasted 0.5 m past the guide's end into the mirror.
    max_speed_m_s: float = bounded(0.3, lo=0.01, hi=10.0)
    # Inside standoff_m (the part's depth), Part-IBVS approaches only a mask of at least this fraction
    # of its target area (control/servo_task.py SmallMaskHold; 0: no check).
    min_area_frac: float = bounded(0.0, lo=0.0, hi=1.0)
    # A capture needs the part's confident keypoint within this many equivalent radii (sqrt(area / pi))
    # of the mask's centroid (mission/keypoint_guide.py keypoint_disagrees; 0: no check).
    max_keypoint_offset: float = bounded(0.0, lo=0.0, hi=100.0)


@dataclass(frozen=True)
class CaptureConfig:
    hold_s: float = bounded(0.5, lo=0.0)
    timeout_s: float = bounded(5.0, lo=0.1)


@dataclass(frozen=True)
class PerceptionLostConfig:
    """No detection of the target for ``lost_after_s``: hover ``wait_s``, back off, retry, else skip."""

    lost_after_s: float = bounded(1.5, lo=0.0, lo_open=True)
    wait_s: float = bounded(2.0, lo=0.0)
    retries: int = bounded(1, lo=0)
    timeout_s: float = bounded(40.0, lo=0.1)


@dataclass(frozen=True)
class TimeoutConfig:
    hover_s: float = bounded(1.0, lo=0.0)


@dataclass(frozen=True)
class AbortConfig:
    low_battery_pct: float = bounded(20.0, lo=0.0, hi=100.0)
    link_lost_s: float = bounded(1.0, lo=0.0, lo_open=True)  # while shorter: hover (the telemetry is stale)
    hold_s: float = bounded(3.0, lo=0.0)
    # No new perception result for this long (video stopped or frozen, perception stalled): no command
    # toward the car's estimated centre (before the induction: hover) until one comes.
    frame_gap_s: float = bounded(0.5, lo=0.0, lo_open=True)
    # The odometry moving further than this plus twice the speed limit times the time since the last pose
    # is a jump (an EKF reset, a glitch): abort, the car estimate no longer matches where the drone is.
    odometry_jump_m: float = bounded(1.0, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class SpeedConfig:
    """Saturation of every command the mission emits (the safety filter clips again downstream)."""

    max_xy_m_s: float = bounded(1.0, lo=0.01, hi=20.0)
    max_z_m_s: float = bounded(0.5, lo=0.01, hi=10.0)
    max_yaw_rate_deg_s: float = bounded(30.0, lo=0.1, hi=360.0)


@dataclass(frozen=True)
class LandingConfig:
    behaviour: Literal["land", "return"] = "land"


@dataclass(frozen=True)
class MissionConfig:
    takeoff: TakeoffConfig = field(default_factory=TakeoffConfig)
    offboard: OffboardConfig = field(default_factory=OffboardConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    induction: InductionConfig = field(default_factory=InductionConfig)
    side_pbvs: PbvsConfig = field(default_factory=PbvsConfig)
    side_ibvs: ImageServoConfig = field(default_factory=lambda: ImageServoConfig(
        centroid_tol_pct=10.0, area_tol_pct=20.0, timeout_s=20.0))
    part_ibvs: ImageServoConfig = field(default_factory=ImageServoConfig)
    part_guide: KeypointGuideConfig = field(default_factory=KeypointGuideConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    reverse_pbvs: PbvsConfig = field(default_factory=lambda: PbvsConfig(
        position_tol_m=0.3, yaw_tol_deg=10.0, converged_frames=3, timeout_s=40.0))
    perception_lost: PerceptionLostConfig = field(default_factory=PerceptionLostConfig)
    timeout: TimeoutConfig = field(default_factory=TimeoutConfig)
    abort: AbortConfig = field(default_factory=AbortConfig)
    speeds: SpeedConfig = field(default_factory=SpeedConfig)
    landing: LandingConfig = field(default_factory=LandingConfig)


@dataclass(frozen=True)
class _MissionFile:
    category_file: str
    template_file: str
    sides: tuple[SideSpec, ...]
    config: MissionConfig = field(default_factory=MissionConfig)


# --- loading -------------------------------------------------------------------------------


def _resolve(name: str, base: Path) -> Path:
    """A file named in the mission: absolute, beside the mission file, else shipped in config/."""
    p = Path(name)
    if p.is_absolute():
        return p
    return base / p if (base / p).exists() else config_path(name)


def load_mission(path: str | Path | None = None) -> tuple[MissionPlan, MissionConfig]:
    """The mission in ``path`` (default: the shipped car inspection) as (plan, config).

    Checks that sides are unique and at least two (a ring), every part is an
    instance of the category and is asked only once. The template file is only
    named here (pose induction loads it).
    """
    path = Path(config_path(DEFAULT_MISSION) if path is None else path)
    source = str(path)
    raw = read_yaml(path)
    mf = from_dict(_MissionFile, {} if raw is None else raw, source=source)
    cat_path = _resolve(mf.category_file, path.parent)
    if not cat_path.exists():
        raise ConfigError(source, "category_file", f"file not found: {mf.category_file}")
    category = load_category(cat_path)
    _check_sides(mf.sides, category, source)
    plan = MissionPlan(mf.category_file, mf.template_file, mf.sides, category)
    return plan, mf.config


def _check_sides(sides: tuple[SideSpec, ...], category: Category, source: str) -> None:
    names = [s.name for s in sides]
    if len(sides) < 2:
        raise ConfigError(source, "sides", f"needs at least two sides in ring order, got {len(sides)}")
    seen: dict[str, str] = {}
    for i, side in enumerate(sides):
        if side.name in names[:i]:
            raise ConfigError(source, f"sides[{i}].name", f"duplicate side {side.name!r}")
        for group in ("parts", "available"):
            for j, part in enumerate(getattr(side, group)):
                key = f"sides[{i}].{group}[{j}].name"
                if part.name not in category.instance_names:
                    raise ConfigError(source, key, f"unknown part {part.name!r} (category instances: "
                                      f"{', '.join(category.instance_names[1:])})")
                if group == "parts" and part.name in seen:
                    raise ConfigError(source, key, f"part {part.name!r} already asked on side "
                                      f"{seen[part.name]!r}")
                if group == "parts":
                    seen[part.name] = side.name
    if not seen:
        raise ConfigError(source, "sides", "the plan asks for no part on any side")
