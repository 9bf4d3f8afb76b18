"""What the mission knows of the car: the template placed in the world and the keypoints behind it.

:class:`CarEstimate` holds the induction (the template car fitted to the reconstructed keypoints,
sec. 5.4, eq. 2: its pose, scale, vantage poses and hull), the reconstructed keypoints in world
NED, every sighting of them (mission/reestimate.py ``KeypointTracks``) and the jump guard that
keeps a bad re-induction from moving the car (mission/induction_guard.py). The behaviours ask it
for depths, vantages and the hull, and hand it observations to re-estimate from; the estimate
changes only in :meth:`CarEstimate.start` (the first induction) and :meth:`CarEstimate.take_due` (a
re-estimation that :meth:`CarEstimate.reestimate` started ``JOB_DELAY_TICKS`` mission ticks earlier
and that ran off the tick: mission/jobs.py; :func:`refit` is that job).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from control.alignment import RANSAC_THRESHOLD_M
from control.geometry import Pose
from control.template_library import fit_library, load_template

from .controllers import face_corrected_hull_world
from .induction_guard import JumpGuard, hidden_keypoints
from .jobs import JOB_DELAY_TICKS, Jobs
from .reestimate import KeypointTracks, improved_points, parallax_deg, parallax_weights, solve_pending


class CarEstimate:
    """The car as reconstructed so far (None-induction until the first induction succeeds).

    ``emit(kind, **data)`` reports the estimate's events (``induction_failed``, ``reinduced``,
    ``keypoints_hidden``, ``reinduction_refused`` / ``reinduction_jump_accepted``) through the
    mission; ``rng`` is the mission's (the fits' RANSAC draws from it); ``jobs`` computes the
    re-estimation off the tick (mission/jobs.py)."""

    def __init__(self, plan, cfg, ctl, camera, rng: np.random.Generator, emit: Callable[..., None], jobs: Jobs):
        self.plan, self.cfg, self.ctl, self.camera, self.rng, self._emit = plan, cfg, ctl, camera, rng, emit
        self.jobs = jobs
        self.last_taken_tick: int | None = None  # the mission tick the last job was taken at
        self._job: tuple[int, object] | None = None  # (tick started, handle) of the re-estimation in flight
        self.induction = None
        self.points_world: dict[str, np.ndarray] = {}
        # keypoint -> (uv, T_world_cam) of its first sighting after induction (two-view additions)
        self.first_sightings: dict[str, tuple[np.ndarray, object]] = {}
        self.tracks: KeypointTracks | None = None
        self.jump_guard: JumpGuard | None = None
        self._hidden_names: tuple = ()
        self._hull_key, self._hull = None, None
        if fits_library(cfg.induction):
            # Read the library now, before the flight: its six YAMLs took ~0.55 s to parse (pure-Python yaml) in
            # the mission step that induced, which overran the 0.3 s command watchdog (ArduCopter SITL, CPU hog)
            for name in cfg.induction.templates:
                load_template(name)

    # --- what the behaviours ask ---------------------------------------------------------------

    def vantage(self, side: str) -> Pose:
        return self.induction.vantage_T_world_cam[side]

    @staticmethod
    def depth_to(point_world, T_world_cam: Pose) -> float:
        """Depth along the optical axis to a world point (at least 0.3 m)."""
        return max(0.3, float(T_world_cam.R[:, 2] @ (np.asarray(point_world) - T_world_cam.t)))

    def part_point_world(self, part: str) -> np.ndarray:
        """Where the reconstruction puts the part: its triangulated keypoint, else the placed
        template's, else the car centre."""
        kp = self.plan.category.keypoint_of_instance(part)
        point = self.points_world.get(kp)
        if point is None and kp is not None:
            point = self.ctl.keypoint_world(self.induction, kp)
        if point is None:
            point = self.induction.T_world_template.t
        return np.asarray(point, dtype=float)

    def part_depth_m(self, part: str, T_world_cam: Pose) -> float:
        """Depth of the part from the reconstruction (``part_point_world``; docs/design.md "Pitfalls":
        the depth comes from the reconstruction)."""
        return self.depth_to(self.part_point_world(part), T_world_cam)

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
                                                   self.plan.category.faces, self.cfg.induction.face_stretch)
        return self._hull

    # --- the first induction -------------------------------------------------------------------

    def induce(self, points: dict, quality: dict[str, float] | None = None):
        """Induction from points, or None (with an event) if it fails or fits badly (:func:`fit_template`)."""
        if quality is None:
            quality = {} if self.tracks is None else self.tracks.quality
        induction, event = fit_template(self.ctl.induce, points, quality, self.cfg.induction, self.rng)
        if event is not None:
            self._emit(event[0], **event[1])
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

    def reestimate(self, obs, tick: int) -> None:
        """Keep the frame's sightings; triangulate keypoints first seen earlier from far enough
        away; every ``refine_every_s`` re-triangulate all from their sightings; re-induce.

        The re-triangulation and the fit run as one job (mission/jobs.py), started on a snapshot at
        mission tick ``tick`` and taken by :meth:`take_due` at tick ``tick + JOB_DELAY_TICKS``, whatever
        the state then: at most one is in flight, and while it is, no other is started (the estimate it
        was computed against stays the one it is checked against)."""
        c = self.cfg.induction
        if not c.reestimate:
            return
        d = obs.detections
        if d is None or obs.pose_at_capture is None:
            return
        T = self.ctl.camera_pose(obs.pose_at_capture)
        names = self.plan.category.keypoint_names
        seen = self.visible(np.flatnonzero(np.asarray(d.keypoint_conf) >= self.cfg.stereo.min_conf), T)
        if self.tracks is not None:
            self.tracks.add_frame(d.frame_index, [names[k] for k in seen],
                                  np.asarray(d.keypoints_px, float)[seen], T, obs.time_s)
        added = self._add_new_keypoints(d, seen, T)
        if self._job is not None:
            return
        pending, cached = self._refine_inputs(obs.time_s)
        quality = {} if self.tracks is None else dict(self.tracks.quality)
        if not added and not pending and not improved_points(cached, quality, c.refine_min_views,
                                                             c.reestimate_min_parallax_deg, c.refine_gain):
            return  # nothing to solve and nothing better: no job
        # the job draws from the mission's rng: after the first induction only this one job in flight does
        self._job = (tick, self.jobs.start(partial(
            refit, added, pending, cached, dict(self.points_world), quality, self.ctl.induce, self.rng,
            self.camera, self.ctl.triangulate_views, c)))
        self.take_due(tick, obs.time_s)  # at once when JOB_DELAY_TICKS is 0

    def take_due(self, tick: int, time_s: float) -> None:
        """Apply the job in flight if it was started ``JOB_DELAY_TICKS`` ticks ago or more and the jobs
        say it is ready (a waiting worker: always; real time: once it is done); ``last_taken_tick``."""
        if self._job is None or tick - self._job[0] < JOB_DELAY_TICKS:
            return
        ready = getattr(self.jobs, "ready", None)
        if ready is not None and not ready(self._job[1], tick):
            return
        self.last_taken_tick = tick
        r, self._job = self._job[1].result(), None
        if self.tracks is not None:
            for name, (version, solution) in r.solved.items():
                self.tracks.store(name, version, solution)
        for kind, data in r.events:
            self._emit(kind, **data)
        if r.induction is None or not self.plausible(r.induction, time_s, r.added, r.refined):
            return
        self.points_world, self.induction = r.points, r.induction
        if self.tracks is not None:
            self.tracks.quality.update(r.quality)
        self._emit("reinduced", added=sorted(r.added), refined=sorted(r.refined),
                   residual_m=float(r.induction.residual_m), scale=float(r.induction.scale),
                   **fit_record(r.induction, r.points))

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
        """Whether a re-induction may replace the estimate: the jump guard accepts it (an event when it
        refuses, or a jump is confirmed)."""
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

    def _refine_inputs(self, time_s: float) -> tuple[dict, dict]:
        """When a refine is due, what it solves (``KeypointTracks.refine_inputs``); else ({}, {})."""
        c, tracks = self.cfg.induction, self.tracks
        if (c.refine_every_s <= 0 or tracks is None or self.ctl.triangulate_views is None
                or time_s - tracks.last_refine_s < c.refine_every_s):
            return {}, {}
        tracks.last_refine_s = time_s
        return tracks.refine_inputs(self.points_world, c.refine_min_views)


def fit_record(induction, points: dict) -> dict:
    """What an induction event records of the fit, so that a run folder shows why the car was placed where
    it was: the template's placement (yaw, origin), the keypoints it was fitted to (world NED) and which
    of them it explains."""
    T = induction.T_world_template
    template = getattr(induction, "template", None)  # None: the mission bench's induction double
    return {"template": None if template is None else template.name,
            "placement": {"yaw_deg": round(float(np.degrees(T.yaw)), 3), "t_m": [round(float(v), 4) for v in T.t]},
            "points_world_m": {k: [round(float(v), 4) for v in p] for k, p in sorted(points.items())},
            "inliers": inlier_names(induction)}


# --- the pure halves (the job runs these off the tick) ---------------------------------------


def fits_library(c) -> bool:
    """Whether induction config ``c`` fits the template library (several members, similarity) or one template."""
    return len(c.templates) > 1 and c.method == "similarity"


def fit_template(induce, points: dict, quality: dict[str, float], c, rng: np.random.Generator):
    """(induction, None), or (None, (event kind, data)) when it fails or fits worse than ``c.max_residual_m``.

    With several ``c.templates`` (similarity method) each is fitted and the best kept
    (control/template_library.py).
    With ``c.weight_parallax_deg`` the fit weighs each point by its triangulation quality
    (mission/reestimate.py ``parallax_weights``)."""
    weights = parallax_weights(points, quality, c.weight_parallax_deg)
    extra = {} if weights is None else {"weights": weights}
    try:
        if fits_library(c):
            induction = fit_library(induce, points, c.templates, method=c.method, rng=rng, **extra)
        else:
            induction = induce(points, method=c.method, rng=rng, **extra)
    except ValueError as exc:
        return None, ("induction_failed", {"reason": str(exc)})
    if induction is None or float(induction.residual_m) > c.max_residual_m:
        residual = None if induction is None else float(induction.residual_m)
        return None, ("induction_failed", {"reason": "residual too large", "residual_m": residual})
    span = inlier_span_m(points, induction.inliers)
    if span < c.min_span_m:
        return None, ("induction_failed", {"reason": f"inliers span {span:.2f} m < min_span_m {c.min_span_m:g} m: "
                                                     "the yaw is not pinned", "span_m": span,
                                           "inliers": inlier_names(induction)})
    return induction, None


def inlier_names(induction) -> list[str]:
    """The keypoints the fit explains, sorted."""
    return sorted(n for n, ok in induction.inliers.items() if ok)


def inlier_span_m(points: dict, inliers: dict[str, bool]) -> float:
    """The largest horizontal (north-east) distance between two of the fit's inlier points, m."""
    xy = np.array([np.asarray(points[n], float)[:2] for n, ok in inliers.items() if ok and n in points]).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.max(np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)))


@dataclass(frozen=True, eq=False)
class Refit:
    """A re-estimation job's result: the solutions to cache, the added and refined points, the new
    points and qualities, the induction on them (None: none was needed, or it failed: ``events``)."""

    solved: dict
    added: dict
    refined: dict
    points: dict
    quality: dict
    induction: object | None
    events: list


def refit(added: dict, pending: dict, cached: dict, points_world: dict, quality: dict, induce, rng,
          camera, triangulate_views, c) -> Refit:
    """The re-estimation job, a pure function of its snapshot: the changed keypoints solved from all
    their sightings, those ``c.refine_gain``-fold better kept, and the template fitted to the
    reconstruction with them and the ``added`` ones."""
    solved = solve_pending(pending, camera, triangulate_views)
    solutions = {n: cached[n] if n in cached else solved[n][1] for n in points_world if n in cached or n in solved}
    refined = improved_points(solutions, quality, c.refine_min_views, c.reestimate_min_parallax_deg, c.refine_gain)
    changed = {**added, **refined}
    if not changed:
        return Refit(solved, added, refined, points_world, quality, None, [])
    new = {**points_world, **{n: p for n, (p, _) in changed.items()}}
    quality = {**quality, **{n: q for n, (_, q) in changed.items()}}
    induction, event = fit_template(induce, new, quality, c, rng)
    return Refit(solved, added, refined, new, quality, induction, [] if event is None else [event])
