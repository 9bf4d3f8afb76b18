"""The real control laws of ``control/`` bound into the mission's :class:`Controllers` bundle.

``controllers_from_control(camera, camera_cfg)`` gives what the runner passes
to :class:`mission.machine.Mission`: triangulation (``control.triangulation``),
pose induction on the template (``control.pose_induction``, eq. 2), PBVS over
4 DOF (``control.pbvs``, eq. 3-4), image servoing on mask moments
(``control.ibvs`` / ``control.moments``, eq. 11-13) and corner waypoints on
the ellipse of ``control.pbvs.ellipse_waypoints`` (sec. 6.1). The camera
mount (tilt, stabilised or fixed, lever arm) comes from ``CameraConfig``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from config import CameraConfig
from control.geometry import PinholeCamera, Pose, T_world_cam, wrap_angle
from control.ibvs import DEFAULT_FEATURES, FEATURE_SETS, AdaptiveGain, J_cam_body4, Limits4, servo_command
from control.moments import MomentFeatures, NormalisedMomentFeatures, pct_to_area
from control.pbvs import PbvsGains, ellipse_waypoints, pbvs_velocity
from control.pose_induction import TemplateModel, induce_vantage_poses
from control.triangulation import triangulate, triangulate_views
from control.types import PoseNed, VelocityBodyFrd

from .controllers import Controllers
from .plan import MaskTarget


@dataclass(frozen=True)
class ServoTuning:
    """Gains and limits of the bound control laws (the mission saturates again with its speeds)."""

    pbvs: PbvsGains = PbvsGains()
    ibvs_gain: AdaptiveGain = AdaptiveGain(gain_at_zero=1.0, gain_at_infinity=0.4, slope_at_zero=5.0)
    limits: Limits4 = Limits4()
    corner_step_rad: float = np.pi / 4
    # Image-servo features: "centroid_area" ([x_g, y_g, a], eq. 13) or "normalised" (Tahri &
    # Chaumette's decoupled [x_n, y_n, a_n]); the moments' interaction matrix: "classical"
    # (Chaumette 2004) or "simplified" (eq. 13 as the paper prints it). control/ibvs.py.
    features: str = DEFAULT_FEATURES
    moments_variant: str = "classical"

    def __post_init__(self):
        if self.features not in FEATURE_SETS:
            raise ValueError(f"ServoTuning.features: {self.features!r} not in {FEATURE_SETS}")
        if self.moments_variant not in ("classical", "simplified"):
            raise ValueError(f"ServoTuning.moments_variant: {self.moments_variant!r} not classical or simplified")


def mount_pose_fn(camera_cfg: CameraConfig):
    """``PoseNed -> T_world_cam`` for the configured mount (control.geometry.T_world_cam)."""
    tilt = float(np.radians(camera_cfg.tilt_deg))
    stabilised = camera_cfg.mount == "stabilised"

    def camera_pose(pose: PoseNed) -> Pose:
        return T_world_cam(pose.as_pose(), tilt, camera_cfg.position_body_m, stabilised)
    return camera_pose


def image_servo_fn(camera: PinholeCamera, J: np.ndarray, tuning: ServoTuning):
    """(mask, MaskTarget, depth_m) -> command: features [x_g, y_g, a] toward the target (eq. 11-13)."""

    def image_servo(mask: np.ndarray, target: MaskTarget, depth_m: float) -> VelocityBodyFrd:
        desired_area = pct_to_area(target.area_pct, camera)
        features = MomentFeatures.from_mask(mask, camera)
        desired = np.array([target.x_g, target.y_g, desired_area])
        if tuning.features == "normalised":
            # Z*: the depth where the mask would measure a* (area ~ 1 / Z^2 from the depth now)
            z_star = depth_m * np.sqrt(features.area / desired_area)
            features = NormalisedMomentFeatures.from_moments(features, desired_area, z_star)
            desired = np.array([target.x_g * z_star, target.y_g * z_star, z_star])
        return servo_command(features, desired, depth_m, J, tuning.ibvs_gain, variant=tuning.moments_variant,
                             limits=tuning.limits)
    return image_servo


def corner_waypoints_fn(camera_pose, step_rad: float):
    """Waypoints on the ellipse around the induced hull between two adjacent vantages (sec. 6.1)."""

    def corner_waypoints(induction, side_from: str, side_to: str, T_from: Pose, T_to: Pose,
                         margin_m: float) -> list[Pose]:
        T_wt = induction.T_world_template
        hull = T_wt.inverse().apply(np.asarray(induction.hull_world_m, dtype=float))
        lo, hi = hull.min(axis=0), hull.max(axis=0)
        centre = T_wt.apply(0.5 * (lo + hi))
        semi = 0.5 * (hi - lo)[:2] + margin_m
        angles = []
        for T in (T_from, T_to):
            p = T_wt.inverse().apply(T.t) - 0.5 * (lo + hi)
            angles.append(float(np.arctan2(p[1], p[0])))
        mid = angles[0] + 0.5 * float(wrap_angle(angles[1] - angles[0]))
        centre[2] = 0.5 * (T_from.t[2] + T_to.t[2])
        # two halves, so that a side change of a little over 90 deg stays within the helper's limit
        poses = (ellipse_waypoints(centre, semi, T_wt.yaw, angles[0], mid, step_rad)[1:]
                 + ellipse_waypoints(centre, semi, T_wt.yaw, mid, angles[1], step_rad)[1:-1])
        out = []
        for p in poses:
            T = camera_pose(p)
            out.append(Pose(T.R, p.position_m))
        return out
    return corner_waypoints


def controllers_from_control(camera: PinholeCamera, camera_cfg: CameraConfig,
                             template: TemplateModel | None = None,
                             tuning: ServoTuning = ServoTuning()) -> Controllers:
    """The Controllers bundle of the real control laws for this camera and mount."""
    template = TemplateModel.load() if template is None else template
    J = J_cam_body4(float(np.radians(camera_cfg.tilt_deg)), camera_cfg.position_body_m)
    camera_pose = mount_pose_fn(camera_cfg)

    def keypoint_world(induction, name: str):
        placed = getattr(induction, "template", None) or template  # the library member the fit chose
        p = placed.keypoints.get(name)
        return None if p is None else induction.template_to_world(p)

    return Controllers(
        camera_pose=camera_pose,
        triangulate=triangulate,
        # camera=None: the template's desired views are pixels of the template's own camera.
        induce=partial(induce_vantage_poses, template=template, camera=None),
        pbvs=partial(pbvs_velocity, gains=tuning.pbvs, limits=tuning.limits, J=J),
        image_servo=image_servo_fn(camera, J, tuning),
        corner_waypoints=corner_waypoints_fn(camera_pose, tuning.corner_step_rad),
        keypoint_world=keypoint_world,
        triangulate_views=triangulate_views,
    )
