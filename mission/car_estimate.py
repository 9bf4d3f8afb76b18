"""What the mission knows of the car: the template placed in the world and the keypoints behind it.

:class:`CarEstimate` holds the induction (the template car fitted to the reconstructed keypoints,
sec. 5.4, eq. 2: its pose, scale, vantage poses and hull), the reconstructed keypoints in world
NED, every sighting of them (mission/reestimate.py ``KeypointTracks``) and the jump guard that
keeps a bad re-induction from moving the car (mission/induction_guard.py). The behaviours ask it
for depths, vantages and the hull, and hand it observations to re-estimate from; the estimate
changes only in :meth:`CarEstimate.start` (the first induction) and :meth:`CarEstimate.reestimate`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from control.alignment import RANSAC_THRESHOLD_M
from control.geometry import Pose

from .controllers import face_corrected_hull_world
from .induction_guard import JumpGuard, hidden_keypoints
from .reestimate import KeypointTracks, parallax_deg, parallax_weights, refine_points


class CarEstimate:
    """The car as reconstructed so far (None-induction until the first induction succeeds).

    ``emit(kind, **data)`` reports the estimate's events (``induction_failed``, ``reinduced``,
    ``keypoints_hidden``, ``reinduction_refused`` / ``reinduction_jump_accepted``) through the
    mission; ``rng`` is the mission's (the fits' RANSAC draws from it)."""

    def __init__(self, plan, cfg, ctl, camera, rng: np.random.Generator, emit: Callable[..., None]):
        self.plan, self.cfg, self.ctl, self.camera, self.rng, self._emit = plan, cfg, ctl, camera, rng, emit
        self.induction = None
        self.points_world: dict[str, np.ndarray] = {}
        # keypoint -> (uv, T_world_cam) of its first sighting after induction (two-view additions)
        self.first_sightings: dict[str, tuple[np.ndarray, object]] = {}
        self.tracks: KeypointTracks | None = None
        self.jump_guard: JumpGuard | None = None
        self._hidden_names: tuple = ()
        self._hull_key, self._hull = None, None

    # --- what the behaviours ask ---------------------------------------------------------------

    def vantage(self, side: str) -> Pose:
        return self.induction.vantage_T_world_cam[side]

    @staticmethod
    def depth_to(point_world, T_world_cam: Pose) -> float:
        """Depth along the optical axis to a world point (at least 0.3 m)."""
        return max(0.3, float(T_world_cam.R[:, 2] @ (np.asarray(point_world) - T_world_cam.t)))

    def part_depth_m(self, part: str, T_world_cam: Pose) -> float:
        """Depth of the part from the reconstruction: its triangulated keypoint, else the placed
        template's, else the car centre (docs/design.md "Pitfalls": the depth comes from the reconstruction)."""
        kp = self.plan.category.keypoint_of_instance(part)
        point = self.points_world.get(kp)
        if point is None and kp is not None:
            point = self.ctl.keypoint_world(self.induction, kp)
        if point is None:
            point = self.induction.T_world_template.t
        return self.depth_to(point, T_world_cam)

    def part_nearest_depth_m(self, part: str, T_world_cam: Pose) -> float:
        """The depth floor's depth: the nearer of the part's triangulated and placed-template keypoint
        depths (a keypoint triangulated with little parallax can sit decimetres behind the part), the
        template's pulling it at most the induction's outlier distance (RANSAC_THRESHOLD_M) in front
        of the triangulated one.

        Why the bound: a uniformly scaled template fitted to a car of other proportions misplaces the
        keypoints far from those it was fitted on, and past the induction's own outlier distance its
        keypoint says nothing of this car's part. Measured (lockstep, oracle): a tall city car with a
        0.45 m hood, induced on its left side, had its template headlight 0.72 m in front of the
        triangulated one (itself 0.09 m short of the truth); the floor, on the template's depth, held
        the drone 1.02 m from the headlight, centred, at 1.4 % of the 2 % target, with no safety
        limit acting, until Part-IBVS timed out (40 s) and skipped the part."""
        kp = self.plan.category.keypoint_of_instance(part)
        if kp is None:
            return self.part_depth_m(part, T_world_cam)
        tri, tmpl = self.points_world.get(kp), self.ctl.keypoint_world(self.induction, kp)
        if tri is None:
            return self.part_depth_m(part, T_world_cam) if tmpl is None else self.depth_to(tmpl, T_world_cam)
        z_tri = self.depth_to(tri, T_world_cam)
        if tmpl is None:
            return z_tri
        return max(min(z_tri, self.depth_to(tmpl, T_world_cam)), z_tri - RANSAC_THRESHOLD_M)

    def hull_world(self) -> np.ndarray | None:
        """The induced hull with its faces moved to the reconstructed keypoints (cached)."""
        if self.induction is None:
            return None
        key = (id(self.induction), tuple(sorted(self.points_world)))
        if self._hull_key != key:
            self._hull_key = key
            self._hull = face_corrected_hull_world(self.induction, self.points_world, self.ctl.keypoint_world,
                                                   self.plan.category.faces)
        return self._hull

    # --- the first induction -------------------------------------------------------------------

    def induce(self, points: dict, quality: dict[str, float] | None = None):
        """Induction from points, or None (with an event) if it fails or fits badly.

        With ``induction.weight_parallax_deg`` the fit weighs each point by its
        triangulation quality (``quality``, else the tracks'; mission/reestimate.py)."""
        c = self.cfg.induction
        if quality is None:
            quality = {} if self.tracks is None else self.tracks.quality
        weights = parallax_weights(points, quality, c.weight_parallax_deg)
        extra = {} if weights is None else {"weights": weights}
        try:
            induction = self.ctl.induce(points, method=c.method, rng=self.rng, **extra)
        except ValueError as exc:
            self._emit("induction_failed", reason=str(exc))
            return None
        if induction is None or float(induction.residual_m) > c.max_residual_m:
            residual = None if induction is None else float(induction.residual_m)
            self._emit("induction_failed", reason="residual too large", residual_m=residual)
            return None
        return induction

    def start(self, points: dict, induction, stereo_views, quality: dict[str, float], time_s: float) -> None:
        """The first induction: its points, and tracks seeded with the stereo pair's sightings of them."""
        self.points_world, self.induction = points, induction
        c = self.cfg.induction
        self.tracks = KeypointTracks(c.refine_spacing_m, c.refine_max_views)
        names = self.plan.category.keypoint_names
        for view in stereo_views:
            for k in np.flatnonzero(view["ok"]):
                if names[k] in self.points_world:
                    self.tracks.add(names[k], view["uv"][k], view["T"], time_s)
        self.tracks.quality.update(quality)
        self.tracks.last_refine_s = time_s

    # --- re-estimation in flight ---------------------------------------------------------------

    def reestimate(self, obs) -> None:
        """Keep the frame's sightings; triangulate keypoints first seen earlier from far enough
        away; every ``refine_every_s`` re-triangulate all from their sightings; re-induce."""
        c = self.cfg.induction
        d = obs.detections
        if not c.reestimate or d is None or obs.pose_at_capture is None:
            return
        T = self.ctl.camera_pose(obs.pose_at_capture)
        names = self.plan.category.keypoint_names
        seen = self.visible(np.flatnonzero(np.asarray(d.keypoint_conf) >= self.cfg.stereo.min_conf), T)
        if self.tracks is not None:
            self.tracks.add_frame(d.frame_index, [names[k] for k in seen],
                                  np.asarray(d.keypoints_px, float)[seen], T, obs.time_s)
        added = self._add_new_keypoints(d, seen, T)
        refined = self._refined(obs.time_s)
        if not added and not refined:
            return
        changed = {**added, **refined}
        new = {**self.points_world, **{n: p for n, (p, _) in changed.items()}}
        quality = {} if self.tracks is None else dict(self.tracks.quality)
        quality.update({n: q for n, (_, q) in changed.items()})
        induction = self.induce(new, quality)
        if induction is None or not self.plausible(induction, obs.time_s, added, refined):
            return
        self.points_world, self.induction = new, induction
        if self.tracks is not None:
            self.tracks.quality.update(quality)
        self._emit("reinduced", added=sorted(added), refined=sorted(refined),
                   residual_m=float(induction.residual_m), scale=float(induction.scale))

    def visible(self, seen: np.ndarray, T: Pose) -> np.ndarray:
        """The confident keypoints that the placed template does not hide from camera ``T``."""
        if not self.cfg.induction.hide_far_side or self.induction is None or len(seen) == 0:
            return seen
        names = self.plan.category.keypoint_names
        hidden = hidden_keypoints(self.induction, T.t, [self.ctl.keypoint_world(self.induction, names[k]) for k in seen])
        hidden_names = tuple(names[k] for k in seen[hidden])
        if hidden_names and hidden_names != self._hidden_names:  # reported when the set changes
            self._emit("keypoints_hidden", names=list(hidden_names))
        self._hidden_names = hidden_names
        return seen[~hidden]

    def plausible(self, induction, time_s: float, added, refined) -> bool:
        """The jump guard's verdict on a re-induction (an event when it refuses or confirms a jump)."""
        c = self.cfg.induction
        if self.jump_guard is None:
            self.jump_guard = JumpGuard(c.max_yaw_jump_deg, c.max_shift_m, c.jump_confirm_s)
        ok, report = self.jump_guard.check(self.induction, induction, time_s)
        if report and (ok or report["held_s"] == 0):  # a refused jump is reported when first proposed
            self._emit("reinduction_jump_accepted" if ok else "reinduction_refused", added=sorted(added),
                       refined=sorted(refined), **report)
        return ok

    def _add_new_keypoints(self, d, seen, T) -> dict[str, tuple[np.ndarray, float]]:
        """Two-view triangulation of keypoints not reconstructed yet: first sighting and now."""
        c, first, added = self.cfg.induction, self.first_sightings, {}
        names = self.plan.category.keypoint_names
        for k in seen:
            name = names[k]
            if name in self.points_world:
                continue
            if name not in first:
                first[name] = (np.asarray(d.keypoints_px[k], float), T)
                continue
            uv0, T0 = first[name]
            if np.linalg.norm(T.t - T0.t) < c.reestimate_min_baseline_m:
                continue
            tri = self.ctl.triangulate(self.camera, T0, T, uv0[None], np.asarray(d.keypoints_px[k])[None])
            p = np.asarray(tri.points_world[0])
            par = parallax_deg(p, T0.t, T.t)
            if (bool(tri.ok[0]) and float(tri.reprojection_px[0]) <= c.max_reprojection_px
                    and par >= c.reestimate_min_parallax_deg):
                added[name] = (p, par)
        return added

    def _refined(self, time_s: float) -> dict[str, tuple[np.ndarray, float]]:
        """Keypoints re-triangulated from all their sightings, when due and better."""
        c, tracks = self.cfg.induction, self.tracks
        if (c.refine_every_s <= 0 or tracks is None or self.ctl.triangulate_views is None
                or time_s - tracks.last_refine_s < c.refine_every_s):
            return {}
        tracks.last_refine_s = time_s
        return refine_points(tracks, self.points_world, self.camera, self.ctl.triangulate_views,
                             c.refine_min_views, c.reestimate_min_parallax_deg, c.refine_gain)
