"""Part instances from semantic classes and keypoints (docs/design.md "Perception": part instances,
which wheel, come from connected components and the keypoints).

The segmenter knows classes (``wheel``), the mission needs instances (``wheel_lf``). The
category file says which instances share a class and which keypoints lie on which
instance. For every class:

- one instance (``body``, ``window``, ``mirror_left`` of the car): all its pixels are it;
- several instances (``wheel`` -> lf, rf, lb, rb): the class mask is split into
  8-connected components; components under ``min_component_px``, and all but the largest
  two per instance of the class, are noise. Each
  instance with a confident keypoint (``min_keypoint_conf``) is a candidate; the cost of
  giving a component to an instance is the distance from the instance's keypoint to the
  component's nearest pixel (0 when the keypoint lies on it) plus a tenth of the distance
  to its centroid (ties between touching components). The Hungarian method
  (``scipy.optimize.linear_sum_assignment``) assigns components to instances one to one
  within a gate of ``max_match_dist_frac`` of the car box diagonal, each candidate's cost
  raised by its keypoint's doubt (``conf_cost_frac`` x (1 - conf) x the diagonal: of two
  keypoints on one component the surer wins); a further component
  (a wheel cut in two by the fender) joins the nearest candidate when its keypoint is
  within the size (square root of the area) of the component that candidate already has.

When no instance of the class has a confident keypoint, its likeliest keypoints (any confidence
above 0, their doubt in the cost and in ``instance_conf``) stand in: on close-ups of the evaluation
cars 23 % of the headlight pixels were in frames whose headlight keypoints were all under
``min_keypoint_conf``. And when exactly one instance of the class has no candidate and exactly one
component is left unclaimed after the others were matched, that component is that instance.

What cannot be resolved (noise, no keypoint near it) becomes the
``fallback`` instance (``body`` when the category has one): pixels of the object whose
part is unknown. ``instance_conf`` is the mean class probability over the instance's
pixels, times its keypoint's confidence for keypoint-resolved instances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from config.category import Category

from .config import InstanceConfig


@dataclass(frozen=True, eq=False)
class Instances:
    labels: np.ndarray  # (H, W) uint8 instance ids
    conf: dict[str, float] = field(default_factory=dict)
    unresolved_px: int = 0  # class pixels that became the fallback instance


@dataclass(frozen=True)
class _Component:
    pixels: tuple[np.ndarray, np.ndarray]  # (rows, cols)
    centroid_xy: np.ndarray


class InstanceResolver:
    """Class labels + keypoints -> instance labels, for one category (see the module docstring)."""

    def __init__(self, category: Category, config: InstanceConfig = InstanceConfig()):
        self.category = category
        self.config = config
        names = category.instance_names
        self.fallback = category.instance_id("body") if "body" in names else 0
        self.instances_of_class = [[i for i, inst in enumerate(category.instances) if inst.class_name == c]
                                   for c in category.classes]
        kp_inst = category.keypoint_instance_ids()
        self.keypoints_of_instance = {i: np.flatnonzero(kp_inst == i) for i in range(len(names))}
        # Per keypoint: (its instance, the other instances of that instance's class) for sibling_doubt.
        self.keypoint_siblings = [(int(i), [j for j in self.instances_of_class[category.class_id(
            category.instances[i].class_name)] if j != i]) for i in kp_inst]

    def resolve(self, class_labels: np.ndarray, keypoints_px: np.ndarray, keypoint_conf: np.ndarray,
                class_prob: np.ndarray | None = None) -> Instances:
        """``class_labels`` (H, W) class ids; keypoints in the same pixel grid; ``class_prob`` (H, W):
        the probability of each pixel's class (None: 1)."""
        labels = np.zeros(class_labels.shape, np.uint8)
        prob = np.ones(class_labels.shape, np.float32) if class_prob is None else class_prob
        conf: dict[str, float] = {}
        unresolved = 0
        diag = _diagonal(class_labels > 0)
        for c, members in enumerate(self.instances_of_class):
            if c == 0 or not members:
                continue
            mask = class_labels == c
            if not mask.any():
                continue
            if len(members) == 1:
                labels[mask] = members[0]
                conf[self.category.instances[members[0]].name] = float(prob[mask].mean())
                continue
            unresolved += self._split(mask, members, keypoints_px, keypoint_conf, prob, diag, labels, conf)
        return Instances(labels, conf, unresolved)

    def _split(self, mask, members, uv, kconf, prob, diag, labels, conf) -> int:
        # no confident keypoint of the class: its likeliest ones stand in, their doubt in their cost
        cands = (self._candidates(members, uv, kconf, kconf >= self.config.min_keypoint_conf)
                 or self._candidates(members, uv, kconf, kconf > 0))
        comps = _components(mask, self.config.min_component_px, 2 * len(members))
        small = mask.copy()
        for comp in comps:
            small[comp.pixels] = False
        labels[small] = self.fallback
        unresolved = int(small.sum())
        if not comps:
            return unresolved
        gate = self.config.max_match_dist_frac * diag
        penalty = [(1.0 - kc) * self.config.conf_cost_frac * diag for _, _, kc in cands]
        owner = _assign(comps, [pts for _, pts, _ in cands], gate, penalty)
        claimed = {i for i, _, _ in cands}
        free = [i for i in members if i not in claimed]
        left = [r for r, k in enumerate(owner) if k < 0]
        if cands and any(k >= 0 for k in owner) and len(free) == 1 and len(left) == 1:
            # the class's one instance without a confident keypoint takes its one unclaimed component
            # (a close-up sees both headlights, the far one's keypoint unsure); without a claimed
            # sibling there is nothing to tell its side by
            owner[left[0]] = len(cands)
            kc_free = float(kconf[self.keypoints_of_instance[free[0]]].max(initial=0.0))
            cands = cands + [(free[0], None, kc_free)]
        for comp, k in zip(comps, owner):
            if k < 0:
                labels[comp.pixels] = self.fallback
                unresolved += len(comp.pixels[0])
            else:
                labels[comp.pixels] = cands[k][0]
        for i, _, kc in cands:
            here = labels == i
            if here.any():
                conf[self.category.instances[i].name] = float(prob[here].mean() * kc)
        return unresolved

    def _candidates(self, members, uv, kconf, usable) -> list[tuple[int, np.ndarray, float]]:
        """(instance, its usable keypoints' positions, its best keypoint confidence) of each member with
        at least one usable, finite keypoint."""
        out = []
        for i in members:
            ks = self.keypoints_of_instance[i]
            pts = uv[ks[usable[ks]]]
            if len(pts) and np.isfinite(pts).all():
                out.append((i, pts, float(kconf[ks].max(initial=0.0))))
        return out


def sibling_doubt(resolver: "InstanceResolver", labels: np.ndarray, uv: np.ndarray, conf: np.ndarray,
                  radius_px: int = 2) -> np.ndarray:
    """``conf`` with 0 for each keypoint that sits on a sibling instance of its own part and not on it.

    A hidden far-side wheel's keypoint is often predicted on the near wheel in front of it
    (measured in a CNN flight: its triangulated point misplaces the car model enough for the
    drone to touch the car); once the components are resolved, a ``wheel_rb`` keypoint lying on
    ``wheel_lb`` pixels only is that mistake. ``labels`` and ``uv`` are on the same grid."""
    conf = np.asarray(conf, float).copy()
    h, w = labels.shape
    for k, (i, siblings) in enumerate(resolver.keypoint_siblings):
        if conf[k] <= 0 or not siblings or not np.isfinite(uv[k]).all():
            continue
        x, y = int(round(uv[k, 0])), int(round(uv[k, 1]))
        patch = labels[max(y - radius_px, 0):min(y + radius_px + 1, h), max(x - radius_px, 0):min(x + radius_px + 1, w)]
        if patch.size and np.isin(patch, siblings).any() and not (patch == i).any():
            conf[k] = 0.0
    return conf


def _components(mask: np.ndarray, min_px: int, max_count: int) -> list[_Component]:
    """The ``max_count`` largest 8-connected components of at least ``min_px`` pixels."""
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    order = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")[:max_count]
    out = []
    for j in order:
        x, y, w, h, area = stats[j]
        if area >= min_px:  # search only the component's bounding box
            rows, cols = np.nonzero(lab[y:y + h, x:x + w] == j)
            out.append(_Component((rows + y, cols + x), cents[j]))
    return out


def _assign(comps: list[_Component], points: list[np.ndarray], gate: float,
            penalty: list[float] | None = None) -> list[int]:
    """Index of the candidate owning each component (-1: none); one to one first, then nearest.

    The gate applies to the distance; ``penalty`` (per candidate: its keypoint's doubt) is added
    to the cost of the one-to-one assignment only."""
    if not points:
        return [-1] * len(comps)
    cost = np.array([[_distance(comp, pts) for pts in points] for comp in comps])
    big = 1e9
    gated = np.where(cost <= gate, cost, big)
    doubted = gated if penalty is None else np.where(gated < big, gated + np.asarray(penalty)[None, :], big)
    owner = [-1] * len(comps)
    for r, k in zip(*linear_sum_assignment(doubted)):
        if doubted[r, k] < big:
            owner[r] = int(k)
    size = np.zeros(len(points))  # side of the square of each candidate's matched component
    for r, k in enumerate(owner):
        if k >= 0:
            size[k] = np.sqrt(len(comps[r].pixels[0]))
    for r in range(len(comps)):
        k = int(gated[r].argmin())
        if owner[r] < 0 and gated[r, k] <= size[k]:  # a fragment lies within a part's size of its keypoint
            owner[r] = k
    return owner


def _distance(comp: _Component, pts: np.ndarray) -> float:
    rows, cols = comp.pixels
    best = np.inf
    for x, y in pts:
        nearest = np.sqrt(((cols - x) ** 2 + (rows - y) ** 2).min())
        best = min(best, nearest + 0.1 * float(np.hypot(*(comp.centroid_xy - (x, y)))))
    return best


def _diagonal(car: np.ndarray) -> float:
    ys, xs = np.nonzero(car)
    if len(xs) == 0:
        return float(np.hypot(*car.shape))
    return float(np.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
