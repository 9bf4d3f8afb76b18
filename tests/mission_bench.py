"""A kinematic test bench for the mission: synthetic observations, no network, no clock, no sim.

The car stands 6 m north of the start, facing the drone (yaw pi), so the
drone starts in front of it. Test doubles stand in for the control laws:
PBVS is a proportional law, image servoing a constant nudge, triangulation
and induction return the scene's truth (or whatever a test asks). The
"detector" draws part masks as centred squares of a chosen area, so what a
state sees is set by the test, not by a renderer.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from control.geometry import PinholeCamera, Pose, R_body_cam, rot_z, T_world_cam, wrap_angle
from control.types import PoseNed, VelocityBodyFrd
from mission.controllers import Controllers, optical_heading_rad
from mission.machine import Mission
from mission.observation import Action, Observation, VehicleStatus
from mission.plan import load_mission
from perception.types import Detections

CAMERA = PinholeCamera.from_intrinsics(80.0, 80.0, 80.0, 60.0, 160, 120)
TILT_RAD = np.radians(10.0)
T_WORLD_CAR = Pose(rot_z(np.pi), np.array([6.0, 0.0, 0.0]))
SIDE_BEARING_RAD = {"front": 0.0, "right": np.pi / 2, "back": np.pi, "left": -np.pi / 2}
VANTAGE_RANGE_M, VANTAGE_HEIGHT_M = 5.0, 2.5


def camera_pose(pose: PoseNed) -> Pose:
    return T_world_cam(pose.as_pose(), TILT_RAD)


def vantage(bearing_rad: float) -> Pose:
    p_car = VANTAGE_RANGE_M * np.array([np.cos(bearing_rad), np.sin(bearing_rad), 0.0])
    p = T_WORLD_CAR.apply(p_car)
    p[2] = -VANTAGE_HEIGHT_M
    look = T_WORLD_CAR.t - p
    return Pose(rot_z(np.arctan2(look[1], look[0])) @ R_body_cam(TILT_RAD), p)


@dataclass(frozen=True, eq=False)
class FakeInduction:
    T_world_template: Pose = T_WORLD_CAR
    scale: float = 1.0
    residual_m: float = 0.05
    vantage_T_world_cam: dict = field(
        default_factory=lambda: {s: vantage(b) for s, b in SIDE_BEARING_RAD.items()})
    hull_world_m: np.ndarray = field(default_factory=lambda: T_WORLD_CAR.apply(np.array(
        [[x, y, z] for x in (-2.2, 2.2) for y in (-0.9, 0.9) for z in (0.0, -1.5)])))
    inliers: dict = field(default_factory=dict)  # {keypoint: inlier?} of the fit; empty: not checked


@dataclass(frozen=True)
class FakeTriangulation:
    points_world: np.ndarray
    ok: np.ndarray
    reprojection_px: np.ndarray


class Doubles:
    """Controllers whose behaviour a test can change (and whose calls it can inspect)."""

    def __init__(self):
        self.tri_ok = True
        self.induction: FakeInduction | None = FakeInduction()
        self.induce_error: str | None = None
        self.pbvs_gain = 1.0
        self.servo_calls: list[tuple] = []
        self.induce_calls: list[dict] = []

    def triangulate(self, camera, T_a, T_b, uv_a, uv_b):
        n = len(uv_a)
        return FakeTriangulation(np.tile(T_WORLD_CAR.t, (n, 1)), np.full(n, self.tri_ok), np.zeros(n))

    def induce(self, points, method, rng, weights=None):
        self.induce_calls.append({"points": dict(points), "method": method, "weights": weights})
        if self.induce_error:
            raise ValueError(self.induce_error)
        return self.induction

    def pbvs(self, T_now: Pose, T_goal: Pose) -> VelocityBodyFrd:
        heading = optical_heading_rad(T_now)
        v_world = self.pbvs_gain * (T_goal.t - T_now.t)
        yaw_rate = self.pbvs_gain * float(wrap_angle(optical_heading_rad(T_goal) - heading))
        return VelocityBodyFrd.from_ned(v_world, heading, yaw_rate)

    def image_servo(self, mask, target, depth_m) -> VelocityBodyFrd:
        self.servo_calls.append((target, depth_m))
        return VelocityBodyFrd(0.01, 0.0, 0.0, 0.0)

    def controllers(self) -> Controllers:
        return Controllers(camera_pose, self.triangulate, self.induce, self.pbvs, self.image_servo)


def square_mask(area_pct: float, shape=(CAMERA.height_px, CAMERA.width_px), centre=None):
    h, w = shape
    side = max(1, int(round(np.sqrt(area_pct / 100.0 * h * w))))
    cu, cv = (CAMERA.cx, CAMERA.cy) if centre is None else centre
    u0, v0 = int(round(cu - (side - 1) / 2)), int(round(cv - (side - 1) / 2))
    mask = np.zeros(shape, bool)
    mask[max(v0, 0):v0 + side, max(u0, 0):u0 + side] = True
    return mask


class Bench:
    """Mission in a loop with a kinematic vehicle; ``detector(bench) -> labels | None`` per tick."""

    def __init__(self, plan=None, cfg=None, doubles: Doubles | None = None, dt_s: float = 0.05,
                 seed: int = 0, jobs=None, **cfg_overrides):
        base_plan, base_cfg = load_mission()
        self.plan = plan or base_plan
        # The bench's square masks quantise a 2 % headlight to ~4 % off its area, more than the shipped
        # mission's area band, so the bench tests the state machine with a 10 % band.
        cfg = cfg or dataclasses.replace(base_cfg, part_ibvs=dataclasses.replace(base_cfg.part_ibvs,
                                                                                 area_tol_pct=10.0))
        for section, values in cfg_overrides.items():
            cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section),
                                                                           **values)})
        # The doubles' induce stands for one template: the library's choice among members
        # (control/template_library.py) is tested on the real fit (tests/unit/test_template_library.py).
        if "templates" not in cfg_overrides.get("induction", {}):
            cfg = dataclasses.replace(cfg, induction=dataclasses.replace(cfg.induction, templates=("car_template",)))
        # ... and its fit names no inliers among made-up points: the yaw-pinning span (induction.min_span_m)
        # is tested on real fits (tests/unit/test_induction_span.py).
        if "min_span_m" not in cfg_overrides.get("induction", {}):
            cfg = dataclasses.replace(cfg, induction=dataclasses.replace(cfg.induction, min_span_m=0.0))
        self.cfg = cfg
        self.doubles = doubles or Doubles()
        self.mission = Mission(self.plan, cfg, CAMERA, self.doubles.controllers(), seed=seed, jobs=jobs)
        self.dt_s, self.time_s, self.frame = dt_s, 0.0, 0
        self.pose = PoseNed(0.0, 0.0, 0.0, 0.0)
        self.vehicle = VehicleStatus()
        k = len(self.plan.category.keypoints)
        self.keypoint_conf = np.r_[np.ones(min(6, k)), np.zeros(max(k - 6, 0))]
        self.part_area_pct: float | None = None  # None: the plan's A*; 0: part not seen
        self.keypoint_uv = (80.0, 60.0)  # where every keypoint is seen, pixels: on the centred part
        self.car_area_pct = 20.0
        self.detections_on = True
        self.outputs = []

    # what perception "sees": the current part as a centred square, the car around it
    def labels(self) -> np.ndarray:
        labels = square_mask(self.car_area_pct).astype(np.uint8)
        part = self.mission.part
        if part is not None:
            area = self.part_area_pct
            if area is None:
                area = next(p.area_pct for p in self.plan.side(self.mission.side).parts
                            if p.name == part)
            if area > 0:
                labels[square_mask(area)] = self.plan.category.instance_id(part)
        return labels

    def observation(self) -> Observation:
        det = None
        if self.detections_on:
            self.frame += 1
            det = Detections(self.frame, self.time_s, (CAMERA.width_px, CAMERA.height_px),
                             self.labels(), np.tile(np.asarray(self.keypoint_uv, float), (len(self.keypoint_conf), 1)),
                             self.keypoint_conf.copy())
        return Observation(self.time_s, self.pose, det, self.pose if det else None, self.vehicle)

    def tick(self):
        out = self.mission.step(self.observation())
        self.outputs.append(out)
        self._act(out.action)
        if out.command is not None and self.vehicle.offboard_active:
            c = out.command
            p = self.pose.position_m + c.to_ned(self.pose.yaw_rad) * self.dt_s
            self.pose = PoseNed(*p, float(wrap_angle(self.pose.yaw_rad + c.yaw_rate_rad_s * self.dt_s)))
        self.time_s = round(self.time_s + self.dt_s, 9)
        return out

    def _act(self, action: Action) -> None:
        v = self.vehicle
        if action is Action.TAKEOFF:
            self.vehicle = dataclasses.replace(v, armed=True, in_air=True)
            self.pose = dataclasses.replace(self.pose, down_m=-self.cfg.takeoff.altitude_m)
        elif action is Action.START_OFFBOARD:
            self.vehicle = dataclasses.replace(v, offboard_active=True)
        elif action in (Action.HOLD, Action.LAND, Action.RETURN):
            self.vehicle = dataclasses.replace(v, offboard_active=False)
        if action in (Action.LAND, Action.RETURN):
            self.vehicle = dataclasses.replace(self.vehicle, in_air=False)

    def run_until(self, predicate, max_s: float = 300.0):
        """Tick until ``predicate(output)``; the output that satisfied it (AssertionError if never)."""
        end = self.time_s + max_s
        while self.time_s < end:
            out = self.tick()
            if predicate(out):
                return out
        raise AssertionError(f"not reached within {max_s} s; state {self.mission.state}")

    def run_to_state(self, state: str, part: str | None = None, max_s: float = 300.0):
        return self.run_until(lambda o: o.state == state and (part is None or o.part == part), max_s)

    def events(self, kind: str):
        return [e for o in self.outputs for e in o.events if e.kind == kind]

    def states(self) -> list[str]:
        seq = []
        for o in self.outputs:
            if not seq or seq[-1] != o.state:
                seq.append(o.state)
        return seq


