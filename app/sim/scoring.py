"""Ground-truth scoring of captured parts (docs/design.md "Evaluation", the paper's tables 6-7).

Per captured part: the simulator's instance labels rendered at the TRUE camera pose of the
capture frame give the true area ``A`` (percent of the image) and the centroid offset
(``max(|u_g - c_x| / (W/2), |v_g - c_y| / (H/2))``, a fraction of the half-image).
Converged: the right part is visible, the offset is <= ``CENTROID_TOL`` (0.10) and
``|A - A*| <= AREA_TOL_OF_TARGET * A*`` (0.25). A part never captured is not converged and
counts with ``A = 0`` (its residual is ``A*``), so a mission cannot improve its residual by
skipping parts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.geometry import PinholeCamera, Pose

CENTROID_TOL = 0.10  # fraction of the half-image
AREA_TOL_OF_TARGET = 0.25  # |A - A*| <= 0.25 A*


@dataclass(frozen=True)
class PartScore:
    """The ground truth of one planned part at its capture (or its absence)."""

    part: str
    captured: bool
    visible: bool  # the right part has pixels in the true labels of the capture frame
    area_pct: float  # true A, percent of the image (0 when not captured or not visible)
    area_target_pct: float
    centroid_offset: float | None  # fraction of the half-image; None when not visible
    converged: bool

    @property
    def area_error_pct(self) -> float:
        """|A - A*| in percent of the image."""
        return abs(self.area_pct - self.area_target_pct)

    def as_dict(self) -> dict:
        return {"part": self.part, "captured": self.captured, "visible": self.visible,
                "area_pct": self.area_pct, "area_target_pct": self.area_target_pct,
                "area_error_pct": self.area_error_pct, "centroid_offset": self.centroid_offset,
                "converged": self.converged}


def is_converged(area_pct: float, area_target_pct: float, centroid_offset: float | None) -> bool:
    """docs/design.md "Evaluation": offset <= 0.10 of the half-image and |A - A*| <= 0.25 A*."""
    if centroid_offset is None:
        return False
    return centroid_offset <= CENTROID_TOL and abs(area_pct - area_target_pct) <= AREA_TOL_OF_TARGET * area_target_pct


def score_labels(labels: np.ndarray, instance_id: int, part: str, area_target_pct: float,
                 camera: PinholeCamera) -> PartScore:
    """Score the part ``instance_id`` in a true instance-label image (H, W)."""
    if area_target_pct <= 0:
        raise ValueError(f"score_labels: {part}: area_target_pct must be > 0, got {area_target_pct}")
    labels = np.asarray(labels)
    h, w = labels.shape
    v, u = np.nonzero(labels == instance_id)
    if u.size == 0:
        return PartScore(part, True, False, 0.0, float(area_target_pct), None, False)
    area_pct = 100.0 * u.size / (w * h)
    offset = max(abs(float(u.mean()) - camera.cx) / (w / 2.0), abs(float(v.mean()) - camera.cy) / (h / 2.0))
    return PartScore(part, True, True, float(area_pct), float(area_target_pct), float(offset),
                     is_converged(area_pct, area_target_pct, offset))


def not_captured(part: str, area_target_pct: float) -> PartScore:
    """A planned part the mission never captured."""
    return PartScore(part, False, False, 0.0, float(area_target_pct), None, False)


def score_capture(world, T_world_cam: Pose, part: str, area_target_pct: float) -> PartScore:
    """Render ``world``'s true labels at ``T_world_cam`` (the capture frame's true camera pose)
    and score ``part`` (an instance name of the world car's category)."""
    labels = world.renderer.render(world.data, T_world_cam, what=("labels",)).labels
    instance_id = world.car.category.instance_id(part)
    return score_labels(labels, instance_id, part, area_target_pct, world.camera)


@dataclass(frozen=True)
class Totals:
    """Totals over a set of part scores (the paper's table 6 row)."""

    parts: int
    converged: int
    convergence_rate: float  # converged / parts asked
    residual_error_pct: float  # mean |A - A*| over parts, percent of the image
    mean_centroid_offset: float | None  # over visible parts


def totals(scores: list[PartScore]) -> Totals:
    if not scores:
        return Totals(0, 0, 0.0, 0.0, None)
    n_conv = sum(s.converged for s in scores)
    offsets = [s.centroid_offset for s in scores if s.centroid_offset is not None]
    return Totals(len(scores), n_conv, n_conv / len(scores),
                  float(np.mean([s.area_error_pct for s in scores])),
                  float(np.mean(offsets)) if offsets else None)
