"""Re-estimation in flight: every sighting of each keypoint, re-triangulated from all of them.

The first stereo pair (sec. 5.3) has a short baseline: from a start straight
abeam only three keypoints are seen, and their depth can be off by a metre
(measured on suv_b: the induced scale 0.82 instead of ~0.9, the hull estimate
0.5-1.1 m outside the car, so the safety filter kept the drone from its wheels).
The drone then flies around the car and sees the same keypoints from many
places. :class:`KeypointTracks` keeps those sightings (pixel and camera pose at
capture, thinned by camera motion) and :func:`refine_points` solves each
keypoint again from all its views (``control.triangulation.triangulate_views``,
DLT + Gauss-Newton over V views, H&Z sec. 12.2-12.3), keeping the new point
when its *quality* grew: the widest parallax times ``sqrt(V / 2)`` (the depth's
standard deviation falls roughly as 1 / parallax, and as 1 / sqrt(V) with
independent pose noise per view). :func:`parallax_weights` turns the quality
into weights of the similarity fit (inverse depth variance, capped at 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from control.geometry import PinholeCamera, Pose
from .induction_guard import JumpGuard, hidden_keypoints


@dataclass(frozen=True, eq=False)
class Sighting:
    """A keypoint's pixel in one frame and the camera pose at that frame's capture."""

    uv_px: np.ndarray  # (2,)
    T_world_cam: Pose
    time_s: float


def quality_of(parallax_deg: float, n_views: int) -> float:
    """Widest parallax x sqrt(views / 2): a two-view point's quality is its parallax."""
    return float(parallax_deg) * float(np.sqrt(max(n_views, 2) / 2.0))


class KeypointTracks:
    """Sightings per keypoint and the quality of each reconstructed point (mutable, per mission)."""

    def __init__(self, spacing_m: float, max_views: int):
        self.spacing_m, self.max_views = float(spacing_m), int(max_views)
        self.sightings: dict[str, list[Sighting]] = {}
        self.quality: dict[str, float] = {}
        self.last_frame_index: int | None = None
        self.last_refine_s = -np.inf
        self._centres: dict[str, np.ndarray] = {}  # (V, 3) camera centres of each keypoint's sightings
        self._version: dict[str, int] = {}  # bumped whenever a keypoint's sightings change
        self._solved: dict[str, tuple[int, object]] = {}  # (version, triangulation) of the last solve

    def add(self, name: str, uv_px, T_world_cam: Pose, time_s: float) -> bool:
        """Keep the sighting if the camera is ``spacing_m`` from every kept one of ``name``."""
        uv = np.asarray(uv_px, dtype=float).reshape(2)
        if not np.isfinite(uv).all():
            return False
        kept = self.sightings.setdefault(name, [])
        centres = self._centres.get(name, np.empty((0, 3)))
        t = np.asarray(T_world_cam.t, dtype=float)
        if len(centres) and np.linalg.norm(centres - t, axis=1).min() < self.spacing_m:
            return False
        kept.append(Sighting(uv, T_world_cam, float(time_s)))
        centres = np.vstack([centres, t])
        if len(kept) > self.max_views:  # the oldest out: odometry drift makes it the least consistent
            kept.pop(0)
            centres = centres[1:]
        self._centres[name] = centres
        self._version[name] = self._version.get(name, 0) + 1
        return True

    def triangulated(self, name: str, solve: Callable[[list, np.ndarray], object]):
        """``solve(poses, uv)`` of ``name``'s sightings, solved again only when they changed since the last call
        (a refine every second re-solved every keypoint: 0.2-0.4 s per mission step, past the real-time
        runner's 0.3 s command watchdog, though a hovering drone adds no sightings)."""
        version = self._version.get(name, 0)
        cached = self._solved.get(name)
        if cached is None or cached[0] != version:
            cached = (version, solve(*self.views(name)))
            self._solved[name] = cached
        return cached[1]

    def add_frame(self, frame_index, names, uv_px, T_world_cam: Pose, time_s: float) -> None:
        """Sightings of one frame's confident keypoints (each frame once)."""
        if frame_index is not None and frame_index == self.last_frame_index:
            return
        self.last_frame_index = frame_index
        for name, uv in zip(names, uv_px):
            self.add(name, uv, T_world_cam, time_s)

    def views(self, name: str) -> tuple[list[Pose], np.ndarray]:
        kept = self.sightings.get(name, [])
        return [s.T_world_cam for s in kept], np.array([s.uv_px for s in kept]).reshape(-1, 2)


# (camera, [T_world_cam] * V, uv (V, 2)) -> ViewsTriangulation-like (point_world, ok, parallax_deg, n_views)
TriangulateViewsFn = Callable[[PinholeCamera, list, np.ndarray], object]


def refine_points(tracks: KeypointTracks, points_world: dict[str, np.ndarray], camera: PinholeCamera,
                  triangulate_views: TriangulateViewsFn, min_views: int, min_parallax_deg: float,
                  gain: float) -> dict[str, tuple[np.ndarray, float]]:
    """``{name: (point, quality)}`` of the reconstructed keypoints whose quality grew ``gain``-fold.

    Only keypoints already in ``points_world`` are refined (new ones are added by
    the two-view rule of the mission); a refined point needs ``min_views`` used
    views and a widest parallax of at least ``min_parallax_deg``.
    """
    out = {}
    for name in points_world:
        if len(tracks.sightings.get(name, ())) < min_views:
            continue
        res = tracks.triangulated(name, lambda poses, px: triangulate_views(camera, poses, px))
        if not res.ok or res.n_views < min_views or res.parallax_deg < min_parallax_deg:
            continue
        q = quality_of(res.parallax_deg, res.n_views)
        if q >= gain * tracks.quality.get(name, 0.0):
            out[name] = (np.asarray(res.point_world, dtype=float), q)
    return out


def parallax_weights(names, quality: dict[str, float], reference_deg: float) -> dict[str, float] | None:
    """Weight ``min(1, (quality / reference_deg)^2)`` per point (at least 1e-3); None when off."""
    if reference_deg <= 0:
        return None
    return {n: float(np.clip((quality.get(n, reference_deg) / reference_deg) ** 2, 1e-3, 1.0))
            for n in names}


def parallax_deg(point, centre_a, centre_b) -> float:
    """Angle between the two rays to a triangulated point: flying toward a point gives a wide
    baseline but no parallax, and a depth error along the ray (the face's normal)."""
    a, b = np.asarray(point) - np.asarray(centre_a), np.asarray(point) - np.asarray(centre_b)
    cos = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


class Reestimation:
    """The mission's re-estimation (mixed into :class:`mission.behaviours.Behaviours`).

    Attributes (cfg, ctl, camera, plan, points_world, induction, first_sightings,
    _induce, _emit) belong to :class:`mission.machine.Mission`.
    """

    tracks: KeypointTracks | None = None
    jump_guard: JumpGuard | None = None
    _hidden_names: tuple = ()

    def _start_tracks(self, stereo_views, quality: dict[str, float], time_s: float) -> None:
        """Tracks seeded with the stereo pair's sightings of the triangulated keypoints."""
        c = self.cfg.induction
        self.tracks = KeypointTracks(c.refine_spacing_m, c.refine_max_views)
        names = self.plan.category.keypoint_names
        for view in stereo_views:
            for k in np.flatnonzero(view["ok"]):
                if names[k] in self.points_world:
                    self.tracks.add(names[k], view["uv"][k], view["T"], time_s)
        self.tracks.quality.update(quality)
        self.tracks.last_refine_s = time_s

    def _reestimate(self, obs) -> None:
        """Keep the frame's sightings; triangulate keypoints first seen earlier from far enough
        away; every ``refine_every_s`` re-triangulate all from their sightings; re-induce."""
        c = self.cfg.induction
        d = obs.detections
        if not c.reestimate or d is None or obs.pose_at_capture is None:
            return
        T = self.ctl.camera_pose(obs.pose_at_capture)
        names = self.plan.category.keypoint_names
        seen = self._visible(np.flatnonzero(np.asarray(d.keypoint_conf) >= self.cfg.stereo.min_conf), T)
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
        induction = self._induce(new, quality)
        if induction is None or not self._plausible(induction, obs.time_s, added, refined):
            return
        self.points_world, self.induction = new, induction
        if self.tracks is not None:
            self.tracks.quality.update(quality)
        self._emit("reinduced", added=sorted(added), refined=sorted(refined),
                   residual_m=float(induction.residual_m), scale=float(induction.scale))

    def _visible(self, seen: np.ndarray, T: Pose) -> np.ndarray:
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

    def _plausible(self, induction, time_s: float, added, refined) -> bool:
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
