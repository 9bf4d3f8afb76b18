"""What each state does on a tick: a command and, when it is over, "success" or "failure".

Mixed into :class:`mission.machine.Mission`, which owns the transitions. A
``tick_<state>`` method returns ``(command | None, outcome | None)``; an
``enter_<state>`` method prepares the state's scratch data. Convergence tests
are the ones of the mission data (mission/plan.py), counted over consecutive
fresh frames; each frame (``frame_index``) is used once.
"""

from __future__ import annotations

import math

import numpy as np

from control.geometry import Pose
from control.servo_task import (ApproachCap, DepthFloor, ServoContext, ServoIntegral, ServoTask, SmallMaskHold,
                                SpeedCap)
from control.types import VelocityBodyFrd
from perception.types import Detections

from .car_estimate import fit_record
from .controllers import optical_heading_rad
from .keypoint_guide import KeypointGuide
from .observation import MaskMeasurement, Observation
from .part_track import PartTracker
from .plan import ImageServoConfig, MaskTarget, PartSpec, PbvsConfig
from .reestimate import parallax_deg
from .states import identify_side, side_route

HOVER = VelocityBodyFrd.zero()


class Behaviours:
    """State behaviours; attributes (plan, cfg, ctl, car, progress, scratch, ...) belong to Mission."""

    scratch_error: float | None = None
    scratch_servo: dict | None = None  # an image servo's measurement on its newest frame (ticks.jsonl "servo")

    # --- helpers ---------------------------------------------------------------------------

    def _fresh(self, obs: Observation, after_s: float = -np.inf) -> Detections | None:
        """The observation's detections if not used before and captured at or after ``after_s``."""
        d = obs.detections
        if d is None or d.frame_index == self.last_frame_index or d.stamp_s < after_s:
            return None
        self.last_frame_index = d.frame_index
        return d

    def _elapsed(self, obs: Observation) -> float:
        return obs.time_s - self.entered_s

    def _pose_error(self, T_now: Pose, T_goal: Pose) -> tuple[float, float]:
        """(position error m, optical-axis heading error deg) between camera poses."""
        d_yaw = np.angle(np.exp(1j * (optical_heading_rad(T_goal) - optical_heading_rad(T_now))))
        return float(np.linalg.norm(T_goal.t - T_now.t)), float(np.degrees(abs(d_yaw)))

    def _count(self, ok: bool, needed: int) -> bool:
        """Consecutive-frame convergence counter in the state's scratch."""
        self.scratch["count"] = self.scratch.get("count", 0) + 1 if ok else 0
        return self.scratch["count"] >= needed

    def _vantage(self) -> Pose:
        return self.car.vantage(self.side)

    # --- takeoff and offboard --------------------------------------------------------------

    def enter_takeoff(self, obs: Observation) -> None:
        """The height counts from where the drone rests when TAKEOFF begins (home), not from the odometry's
        origin: a real PX4's EKF origin need not be the ground it stands on (SIH on a loaded machine
        reported 0.84 m below the origin at rest, its altitude estimate drifted before arming), and PX4
        climbs to MIS_TAKEOFF_ALT above home. Already in the air: from the origin, as before."""
        down = obs.pose.down_m
        self.scratch["home_down_m"] = down if not obs.vehicle.in_air and math.isfinite(down) else 0.0

    def tick_takeoff(self, obs: Observation):
        c = self.cfg.takeoff
        height = self.scratch.get("home_down_m", 0.0) - obs.pose.down_m
        up = obs.vehicle.in_air and height >= c.altitude_m - c.altitude_tol_m
        return None, "success" if up else None

    def tick_offboard_start(self, obs: Observation):
        return HOVER, "success" if obs.vehicle.offboard_active else None

    # --- stereo initialisation (sec. 5.3) --------------------------------------------------

    def enter_stereo_init(self, obs: Observation) -> None:
        p = self.progress
        self.scratch.update(phase="view_a", baseline_m=self.cfg.stereo.baselines_m[p.stereo_attempt],
                            sign=1.0 if p.stereo_attempt % 2 == 0 else -1.0)

    def _view(self, d: Detections, obs: Observation) -> dict:
        conf = np.asarray(d.keypoint_conf) >= self.cfg.stereo.min_conf
        return {"uv": np.asarray(d.keypoints_px, dtype=float), "ok": conf,
                "T": self.ctl.camera_pose(obs.pose_at_capture), "frame_index": d.frame_index}

    def tick_stereo_init(self, obs: Observation):
        c, s = self.cfg.stereo, self.scratch
        if s["phase"] == "view_a":
            d = self._fresh(obs, after_s=self.entered_s + c.settle_s)
            if d is not None and int(np.sum(d.keypoint_conf >= c.min_conf)) >= c.min_keypoints:
                s.update(phase="move", view_a=self._view(d, obs), start=obs.pose.position_m)
                self._emit("stereo_view", view="a", frame_index=d.frame_index)
            return HOVER, None
        if s["phase"] == "move":
            moved = float(np.hypot(*(obs.pose.position_m - s["start"])[:2]))
            self.scratch_error = s["baseline_m"] - moved
            if moved >= s["baseline_m"] - c.baseline_tol_m:
                s.update(phase="view_b", stopped_s=obs.time_s)
                return HOVER, None
            # Sideways in body FRD: with a front camera, orthogonal to the optical axis.
            return VelocityBodyFrd(0.0, s["sign"] * c.speed_m_s, 0.0, 0.0), None
        d = self._fresh(obs, after_s=s["stopped_s"] + c.settle_s)
        if d is None:
            return HOVER, None
        view = self._view(d, obs)
        common = int(np.sum(s["view_a"]["ok"] & view["ok"]))
        waiting = obs.time_s < s["stopped_s"] + c.settle_s + c.view_b_wait_s
        if common < c.min_keypoints and waiting:
            return HOVER, None  # another frame may label the car as view a did
        s["view_b"] = view
        self._emit("stereo_view", view="b", frame_index=d.frame_index, common_keypoints=common)
        if common < c.min_keypoints:
            return HOVER, "failure"
        self.stereo_views = (s["view_a"], s["view_b"])
        return HOVER, "success"

    # --- pose induction (sec. 5.4, eq. 2) --------------------------------------------------

    def tick_pose_induction(self, obs: Observation):
        a, b = self.stereo_views
        idx = np.flatnonzero(a["ok"] & b["ok"])
        c = self.cfg.induction
        tri = self.ctl.triangulate(self.camera, a["T"], b["T"], a["uv"][idx], b["uv"][idx])
        good = np.asarray(tri.ok, bool) & (np.asarray(tri.reprojection_px) <= c.max_reprojection_px)
        names = self.plan.category.keypoint_names
        points = {names[k]: np.asarray(tri.points_world[i]) for i, k in enumerate(idx) if good[i]}
        if len(points) < c.min_points:
            self._emit("induction_failed", reason=f"{len(points)} triangulated points < {c.min_points}")
            return HOVER, "failure"
        parallax = getattr(tri, "parallax_deg", None)
        quality = {names[k]: (float(parallax[i]) if parallax is not None
                              else parallax_deg(tri.points_world[i], a["T"].t, b["T"].t))
                   for i, k in enumerate(idx) if good[i]}
        induction = self.car.induce(points, quality)
        if induction is None:
            return HOVER, "failure"
        self.car.start(points, induction, (a, b), quality, obs.time_s)
        T_cam = self.ctl.camera_pose(obs.pose)
        start = identify_side(induction, T_cam.t, self.plan.side_names)
        self.progress.route = side_route(self.plan, start)
        self.progress.route_index, self.progress.part_index = 0, -1
        self._emit("induced", points=sorted(points), residual_m=float(induction.residual_m),
                   scale=float(induction.scale), start_side=start, route=list(self.progress.route),
                   **fit_record(induction, points))
        return HOVER, "success"

    # --- PBVS to a side, and back (sec. 6, 7.3) --------------------------------------------

    def enter_side_pbvs(self, obs: Observation) -> None:
        p, side = self.progress, self.side
        waypoints = []
        if p.route_index > 0:
            prev = p.route[p.route_index - 1]
            v = self.car.induction.vantage_T_world_cam
            T_from = v.get(prev) or self.ctl.camera_pose(obs.pose)  # a skipped side: from here
            waypoints = list(self.ctl.corner_waypoints(self.car.induction, prev, side, T_from, v[side],
                                                       self.cfg.side_pbvs.ellipse_margin_m))
        self.scratch["waypoints"] = waypoints + [self._vantage()]

    def _pbvs_to(self, obs: Observation, goal: Pose, c: PbvsConfig, final: bool):
        T = self.ctl.camera_pose(obs.pose)
        err_m, err_deg = self._pose_error(T, goal)
        self.scratch_error = err_m
        if final:
            reached = self._count(err_m <= c.position_tol_m and err_deg <= c.yaw_tol_deg,
                                  c.converged_frames)
        else:
            reached = err_m <= c.waypoint_tol_m
        return self.ctl.pbvs(T, goal), reached

    def tick_side_pbvs(self, obs: Observation):
        wps = self.scratch["waypoints"]
        cmd, reached = self._pbvs_to(obs, wps[0], self.cfg.side_pbvs, final=len(wps) == 1)
        if reached and len(wps) > 1:
            self._emit("waypoint_reached", remaining=len(wps) - 1)
            wps.pop(0)
        elif reached:
            return HOVER, "success"
        self.car.reestimate(obs, self.ticks)
        return cmd, None

    def tick_reverse_pbvs(self, obs: Observation):
        cmd, reached = self._pbvs_to(obs, self._vantage(), self.cfg.reverse_pbvs, final=True)
        self.car.reestimate(obs, self.ticks)
        return (HOVER, "success") if reached else (cmd, None)

    # --- image servoing on masks (sec. 6.1, 7.2) -------------------------------------------

    def _servo_mask(self, obs: Observation, mask_of, target: MaskTarget, c: ImageServoConfig,
                    depth_m, guide=None, floor_depth_m=None, disagrees=None) -> tuple[VelocityBodyFrd, str | None]:
        """One IBVS tick on the mask ``mask_of(detections)``; failure when unseen for lost_after_s.

        ``guide(detections, depth_m)``, when given, stands in for a missing mask (the keypoint
        guide, mission/keypoint_guide.py); a guided frame never counts toward convergence.
        ``floor_depth_m(T)`` (default ``depth_m``) is the depth the ``min_depth_m`` floor checks.
        ``disagrees(detections, mask, T_world_cam)``, when given, vetoes convergence on that frame (a mask
        its part's keypoint contradicts; ``KeypointGuide.keypoint_disagrees``)."""
        s = self.scratch
        s.setdefault("last_seen_s", self.entered_s)
        d = self._fresh(obs)
        T = None if d is None else self.ctl.camera_pose(obs.pose_at_capture)
        z_m = None if d is None else depth_m(T)
        mask, m, guided = (None, None, False) if d is None else self._mask_or_guide(d, mask_of, guide, c, z_m)
        if m is not None and m.pixels >= c.min_mask_px:
            s["last_seen_s"], s["measurement"], s["visible"] = obs.time_s, m, True
            g = self.cfg.part_guide
            constraints = [ApproachCap(c.approach_gain_per_s, c.approach_min_speed_m_s)]
            if guided:
                constraints.append(SpeedCap(g.max_speed_m_s))
            constraints.append(DepthFloor(c.min_depth_m, c.approach_gain_per_s))
            if guide is not None and not guided:  # Part-IBVS: a few pixels of mask are not approached
                constraints.append(SmallMaskHold(g.standoff_m, g.min_area_frac))
            integral = None
            if c.integral_gain_per_s > 0:  # a guided frame (no mask) starts the sum again
                integral = s.setdefault("integral", ServoIntegral(c.integral_gain_per_s, c.integral_max_m_s))
                if guided:
                    integral.reset()
                    integral = None
            task = ServoTask(lambda: self.ctl.image_servo(mask, target, z_m), tuple(constraints), integral)
            ctx = ServoContext(self.ctl.camera_pose(obs.pose), obs.pose.yaw_rad, m.area_pct, target.area_pct, z_m,
                               z_m if floor_depth_m is None else floor_depth_m(T))
            s["command"] = task.command(ctx, obs.time_s)
            offset = m.offset_from_pct(target.x_g, target.y_g, self.camera)
            area_err = m.area_error_pct_of_desired(target.area_pct)
            s["error"] = float(np.linalg.norm([m.x_g - target.x_g, m.y_g - target.y_g,
                                               area_err / 100.0]))
            relaxed = c.relax_after_s is not None and obs.time_s - self.entered_s >= c.relax_after_s
            area_tol = max(c.area_tol_pct, c.relaxed_area_tol_pct) if relaxed else c.area_tol_pct
            near = not guided and offset < c.centroid_tol_pct and area_err < area_tol
            vetoed = near and disagrees is not None and disagrees(d, mask, T)
            if vetoed:
                near = False
                if not s.get("keypoint_veto"):
                    s["keypoint_veto"] = True
                    self._emit("capture_vetoed", part=self.part, reason="mask centroid far from the part's keypoint")
            converged = self._count(near, c.converged_frames)
            s["servo"] = {"frame_index": int(d.frame_index), "area_pct": float(m.area_pct),
                          "target_area_pct": float(target.area_pct), "area_error_pct_of_target": float(area_err),
                          "area_tol_pct": float(area_tol), "offset_pct": float(offset),
                          "centroid_tol_pct": float(c.centroid_tol_pct), "guided": bool(guided), "near": bool(near),
                          "vetoed": bool(vetoed), "count": int(s["count"])}
            if converged:
                self.scratch_error, self.scratch_servo = s["error"], s["servo"]
                return HOVER, "success"
        elif d is not None:
            s["visible"] = False
            self._count(False, c.converged_frames)
            if s.get("integral") is not None:
                s["integral"].reset()
        self.scratch_error, self.scratch_servo = s.get("error"), s.get("servo")
        if obs.time_s - s["last_seen_s"] >= self.cfg.perception_lost.lost_after_s:
            return HOVER, "failure"
        # Between frames keep the last command while the target is in view; else hover.
        return (s["command"] if s.get("visible") else HOVER), None

    def _mask_or_guide(self, d: Detections, mask_of, guide, c: ImageServoConfig, depth_m: float):
        """(mask, measurement, guided): the part's mask, else the guide's disc when there is one."""
        mask = mask_of(d)
        m = None if mask is None else MaskMeasurement.of(mask, self.camera)
        guided = False
        if guide is not None and (m is None or m.pixels < c.min_mask_px):
            disc = guide(d, depth_m)
            if disc is not None:
                mask, m, guided = disc, MaskMeasurement.of(disc, self.camera), True
        if guided != self.scratch.get("guided", False):
            self.scratch["guided"] = guided
            self._emit("keypoint_guide", part=self.part, active=guided)
        return mask, m, guided

    def tick_side_ibvs(self, obs: Observation):
        target = self.plan.side(self.side).car_mask_target
        centre = self.car.induction.T_world_template.t
        cmd, outcome = self._servo_mask(obs, lambda d: d.car_mask, target, self.cfg.side_ibvs,
                                        lambda T: self.car.depth_to(centre, T))
        self.car.reestimate(obs, self.ticks)
        if outcome == "failure":
            self._emit("side_ibvs_lost", side=self.side)
        return cmd, outcome

    def _part_target(self, detections=None) -> MaskTarget:
        """The part's A*, scaled by the perception's area ratio of its class (a CNN whose headlight
        masks cover 87 % of the headlight aims at 0.87 A* of mask: perception/config.py ``area_ratio``)."""
        spec = self._part_spec()
        ratio = 1.0
        if detections is not None and detections.area_ratio:
            cls = self.plan.category.instances[self.plan.category.instance_id(self.part)].class_name
            ratio = float(detections.area_ratio.get(cls, 1.0))
        return MaskTarget(0.0, 0.0, spec.area_pct * ratio)

    def _part_spec(self) -> PartSpec:
        return next(p for p in self.plan.side(self.side).parts if p.name == self.part)

    def _part_tracker(self) -> PartTracker:
        """The tracker of the current part (a new one when the part changes; kept through PERCEPTION_LOST)."""
        tracker = self.part_tracker
        if tracker is None or tracker.instance_name != self.part:
            tracker = self.part_tracker = PartTracker(self.plan.category, self.part)
        return tracker

    def tick_part_ibvs(self, obs: Observation):
        part = self.part
        tracker, target = self._part_tracker(), self._part_target(obs.detections)
        guide = KeypointGuide(self.plan.category, part, self.cfg.part_guide)  # two lookups: the live config
        cmd, outcome = self._servo_mask(obs, tracker.mask, target, self._part_spec().servo(self.cfg.part_ibvs),
                                        lambda T: self.car.part_depth_m(part, T),
                                        guide=lambda d, z_m: guide.mask(d, z_m, target.area_pct),
                                        floor_depth_m=lambda T: self.car.part_nearest_depth_m(part, T),
                                        disagrees=lambda d, mask, T: guide.keypoint_disagrees(
                                            d, mask, self._projected(self.car.part_point_world(part), T)))
        self.car.reestimate(obs, self.ticks)
        if outcome == "success":
            self.last_part_measurement = self.scratch.get("measurement")
        return cmd, outcome

    def _projected(self, point_world, T_world_cam) -> np.ndarray | None:
        """The pixel of a world point in the camera at ``T_world_cam`` (None behind it)."""
        uv, in_front = self.camera.project(T_world_cam.inverse().apply(np.asarray(point_world, float)))
        return uv[0] if in_front[0] else None

    def enter_capture(self, obs: Observation) -> None:
        m = self.last_part_measurement
        self.progress.captured.append(self.part)
        self._emit("part_captured", part=self.part, area_pct=None if m is None else m.area_pct,
                   centroid_offset_pct=None if m is None else m.centroid_offset_pct,
                   frame_index=self.last_frame_index)

    def tick_capture(self, obs: Observation):
        return HOVER, "success" if self._elapsed(obs) >= self.cfg.capture.hold_s else None

    # --- failure states --------------------------------------------------------------------

    def enter_perception_lost(self, obs: Observation) -> None:
        self.interrupted = self.previous_state
        retries = self.progress.retries.get(self.part, 0)
        self.scratch.update(phase="wait", retries=retries)
        self._emit("perception_lost", part=self.part, retries_used=retries)

    def tick_perception_lost(self, obs: Observation):
        s, c = self.scratch, self.cfg.perception_lost
        if s["phase"] == "wait":
            d = self._fresh(obs)
            if d is not None:
                mask = self._part_tracker().mask(d)
                m = None if mask is None else MaskMeasurement.of(mask, self.camera)
                if m is not None and m.pixels >= self.cfg.part_ibvs.min_mask_px:
                    self._emit("perception_regained", part=self.part)
                    return HOVER, "success"
            if self._elapsed(obs) < c.wait_s:
                return HOVER, None
            if s["retries"] >= c.retries:
                return HOVER, "failure"
            self.progress.retries[self.part] = s["retries"] + 1
            s["phase"] = "back_off"
            self._emit("back_off", part=self.part)
        cmd, reached = self._pbvs_to(obs, self._vantage(), self.cfg.reverse_pbvs, final=True)
        return (HOVER, "success") if reached else (cmd, None)

    def tick_timeout(self, obs: Observation):
        return HOVER, "success" if self._elapsed(obs) >= self.cfg.timeout.hover_s else None

    def enter_abort(self, obs: Observation) -> None:
        self._emit("abort", reason=self.abort_reason or "unknown")

    def tick_abort(self, obs: Observation):
        return None, "success" if self._elapsed(obs) >= self.cfg.abort.hold_s else None

    def enter_done(self, obs: Observation) -> None:
        p = self.progress
        self._emit("mission_complete", captured=list(p.captured), skipped=list(p.skipped))

    def tick_done(self, obs: Observation):
        return HOVER, "success"

    def tick_land(self, obs: Observation):
        return None, None

    def tick_return(self, obs: Observation):
        return None, None
