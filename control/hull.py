"""Signed distance from points to the convex hull of a point set (the car's hull estimate).

The hull is scipy's ``ConvexHull`` (Qhull): facet half-spaces ``n . x + d <= 0`` inside, with
unit outward ``n``. Inside, the signed distance is the largest facet offset (negative; exact
for a convex set). Outside, it is the distance to the nearest hull triangle (closest point on
a triangle: Ericson, Real-Time Collision Detection, sec. 5.1.5), so corners and edges are
exact too, not the under-estimate the plane offsets give there. :meth:`ConvexHullDistance.query`
also returns the outward unit direction (the distance's gradient) used to push away.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError


class ConvexHullDistance:
    """Signed distance to the convex hull of ``points_m`` (N, 3), N >= 4 not coplanar."""

    def __init__(self, points_m):
        pts = np.asarray(points_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
            raise ValueError(f"ConvexHullDistance: need (N >= 4, 3) points, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("ConvexHullDistance: points must be finite")
        try:
            hull = ConvexHull(pts)
        except QhullError as exc:
            raise ValueError(f"ConvexHullDistance: degenerate points (coplanar or repeated): {exc}") from None
        self.vertices_m = pts[hull.vertices]
        self.planes = hull.equations  # (F, 4), unit outward normals
        self.triangles_m = pts[hull.simplices]  # (F, 3, 3)
        self.centroid_m = self.vertices_m.mean(axis=0)

    def signed_distance_m(self, p_m) -> np.ndarray | float:
        """Metres from each point to the hull surface, negative inside."""
        d, _ = self.query(p_m)
        return d

    def query(self, p_m) -> tuple[np.ndarray | float, np.ndarray]:
        """(signed distance, outward unit direction) for (3,) or (N, 3) points."""
        p = np.asarray(p_m, dtype=float)
        pts = np.atleast_2d(p)
        offsets = pts @ self.planes[:, :3].T + self.planes[:, 3]  # (N, F)
        best = offsets.argmax(axis=1)
        dist = offsets[np.arange(len(pts)), best]
        direction = self.planes[best, :3].copy()
        outside = dist > 0
        if outside.any():
            q = _closest_on_hull(pts[outside], self.triangles_m)
            gap = pts[outside] - q
            dist[outside] = np.linalg.norm(gap, axis=1)
            direction[outside] = gap / np.maximum(dist[outside], 1e-12)[:, None]
        if p.ndim == 1:
            return float(dist[0]), direction[0]
        return dist, direction


def _closest_on_hull(p: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """The nearest point on any triangle (F, 3, 3) to each point (N, 3)."""
    a, b, c = (tris[None, :, i, :] for i in range(3))
    q = closest_point_on_triangles(p[:, None, :], a, b, c)  # (N, F, 3)
    k = np.linalg.norm(q - p[:, None, :], axis=-1).argmin(axis=1)
    return q[np.arange(len(p)), k]


def closest_point_on_triangles(p, a, b, c) -> np.ndarray:
    """Closest point on triangle abc to p, broadcast over leading axes (Ericson 5.1.5)."""
    ab, ac = b - a, c - a
    d1, d2 = _dot(ab, p - a), _dot(ac, p - a)
    d3, d4 = _dot(ab, p - b), _dot(ac, p - b)
    d5, d6 = _dot(ab, p - c), _dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = _nonzero(va + vb + vc)
    result = a + ab * (vb / denom)[..., None] + ac * (vc / denom)[..., None]  # face region
    shape = result.shape
    cases = [  # lowest priority first; a later true case overwrites
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
         b + (c - b) * ((d4 - d3) / _nonzero((d4 - d3) + (d5 - d6)))[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * (d2 / _nonzero(d2 - d6))[..., None]),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * (d1 / _nonzero(d1 - d3))[..., None]),
        ((d6 >= 0) & (d5 <= d6), np.broadcast_to(c, shape)),
        ((d3 >= 0) & (d4 <= d3), np.broadcast_to(b, shape)),
        ((d1 <= 0) & (d2 <= 0), np.broadcast_to(a, shape)),
    ]
    for mask, value in cases:
        result = np.where(mask[..., None], value, result)
    return result


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def _nonzero(d):
    return np.where(np.abs(d) < 1e-18, 1e-18, d)
