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
        (a hovering drone adds no sightings, and its keypoints are not solved again)."""
        pending, cached = self.refine_inputs([name], 0)
        if name in pending:
            version, poses, uv = pending[name]
            self.store(name, version, solve(poses, uv))
        return self._solved[name][1]

    def refine_inputs(self, names, min_views: int) -> tuple[dict[str, tuple[int, list[Pose], np.ndarray]], dict]:
        """What a refine of ``names`` (those with ``min_views`` sightings) needs, as a snapshot that later
        sightings do not change: ``({name: (version, poses, uv)}`` of those whose sightings changed since
        their last solve, ``{name: solution}`` of the others)."""
        pending, cached = {}, {}
        for name in names:
            if len(self.sightings.get(name, ())) < min_views:
                continue
            version, solved = self._version.get(name, 0), self._solved.get(name)
            if solved is not None and solved[0] == version:
                cached[name] = solved[1]
            else:
                pending[name] = (version, *self.views(name))
        return pending, cached

    def store(self, name: str, version: int, solution) -> None:
        """The solution of ``name``'s sightings at ``version`` (kept while they stay unchanged)."""
        self._solved[name] = (version, solution)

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
    views and a widest parallax of at least ``min_parallax_deg``. (The mission
    does the same in two halves, :meth:`KeypointTracks.refine_inputs` on its tick
    and :func:`solve_pending` + :func:`improved_points` off it.)
    """
    pending, cached = tracks.refine_inputs(points_world, min_views)
    solved = solve_pending(pending, camera, triangulate_views)
    for name, (version, solution) in solved.items():
        tracks.store(name, version, solution)
    solutions = {n: cached[n] if n in cached else solved[n][1] for n in points_world if n in cached or n in solved}
    return improved_points(solutions, tracks.quality, min_views, min_parallax_deg, gain)


def solve_pending(pending: dict, camera: PinholeCamera, triangulate_views: TriangulateViewsFn) -> dict:
    """``{name: (version, solution)}``: each of :meth:`KeypointTracks.refine_inputs`' changed keypoints solved."""
    return {name: (version, triangulate_views(camera, poses, uv)) for name, (version, poses, uv) in pending.items()}


def improved_points(solutions: dict, quality: dict[str, float], min_views: int, min_parallax_deg: float,
                    gain: float) -> dict[str, tuple[np.ndarray, float]]:
    """``{name: (point, quality)}`` of the solutions good enough and ``gain``-fold better than ``quality``."""
    out = {}
    for name, res in solutions.items():
        if not res.ok or res.n_views < min_views or res.parallax_deg < min_parallax_deg:
            continue
        q = quality_of(res.parallax_deg, res.n_views)
        if q >= gain * quality.get(name, 0.0):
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
