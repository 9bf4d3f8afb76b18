"""``mavinspect eval-perception``: score a Perception on a held-out labelled set (sec. 7.1.6, 8.1).

Every sample of ``--data`` (a ``mavinspect dataset synth`` set, docs/dataset-format.md;
make a held-out one from cars training never saw, e.g. ``--cars`` of the evaluation
cars) goes through ``Perception.process``; its Detections are scored against the
labels:

- ``pck``: PCK@0.1 of ``keypoints_px`` over the visible ground-truth keypoints, the
  threshold 0.1 x the longer side of the car's labelled box (``bbox_px``);
- ``per_class_iou``, ``mean_iou`` (parts, background left out), ``pixel_accuracy``:
  the instance labels mapped to semantic classes against the labelled classes;
  ``per_instance_iou`` also scores which wheel/mirror (instance resolution);
  ``per_car``: ``per_part_iou`` and ``mean_part_iou`` of each car (what explains a
  flight: a body-coloured mirror or a silver headlight fails on some shapes only);
  ``per_part_area_ratio``: per part kind, the median (and quartiles) over found parts (at
  least 0.2 % of the image, IoU >= 0.3 with their label) of predicted over labelled pixels
  (below 1: found masks are too small; ``area_ratio`` in config/perception.yaml calibrates it).

Sequences: a sample that carries ``"sequence": {"id": ..., "frame": ...}`` belongs to
an image sequence (consecutive frames of one camera path); sequences are run in
frame order, with a fresh perception (so a fresh fusion state) per sequence, and
every other sample on its own. With ``--fusion both`` the set is scored without and
with multiview fusion (``by_fusion.off`` / ``by_fusion.on``; on single images the
two agree, since fusion needs a previous frame); the top-level figures are those
without fusion (or with it for ``--fusion on``).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from perception.datasets.synthetic import SyntheticSet
from perception.metrics import (KeypointScore, SegmentationScore, matched_area_ratios, mean_iou, merge_classes,
                                per_class_iou, side_free_name)
from perception.types import Perception

PCK_ALPHA = 0.1
FRAME_PERIOD_S = 0.1  # stamp of frame n of a sequence when the sample has no stamp_s


def sequences_of(records: list[dict]) -> list[list[int]]:
    """Sample positions grouped into sequences (in frame order); samples without ``sequence`` alone."""
    groups: dict = {}
    order: list = []
    for i, rec in enumerate(records):
        seq = rec.get("sequence")
        key = ("seq", seq["id"]) if isinstance(seq, dict) and "id" in seq else ("single", i)
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(i)
    frame = lambda i: (records[i].get("sequence") or {}).get("frame", 0)  # noqa: E731
    return [sorted(groups[k], key=frame) for k in order]


class _Scores:
    """Keypoint, class and instance scores of one pass over the set, and the per-stage timings."""

    def __init__(self, category):
        self.category = category
        self.lut = category.instance_to_class_lut()
        self.keypoints = KeypointScore(category.keypoint_names, PCK_ALPHA)
        self.classes = SegmentationScore(category.classes)
        self.instances = SegmentationScore(category.instance_names)
        self.per_car: dict[str, list] = {}  # car -> [SegmentationScore, samples]
        self.area_ratios: dict[str, list[float]] = {}  # part kind -> matched area ratio per found part
        self.timings: dict[str, list[float]] = {}

    def add(self, sample, det) -> None:
        truth = sample.instance_labels
        pred = np.asarray(det.instance_labels)
        if pred.shape != truth.shape:
            raise ValueError(f"sample {sample.index}: detections are {pred.shape[::-1]}, the image {truth.shape[::-1]}")
        self.classes.add(self.lut[truth], self.lut[pred])
        self.instances.add(truth, pred)
        for k, ratio in matched_area_ratios(truth, pred, len(self.category.instance_names)).items():
            kind = side_free_name(self.category.instances[k].class_name)
            self.area_ratios.setdefault(kind, []).append(ratio)
        car = getattr(sample, "car", None)
        if car:
            entry = self.per_car.setdefault(str(car), [SegmentationScore(self.category.classes), 0])
            entry[0].add(self.lut[truth], self.lut[pred])
            entry[1] += 1
        if sample.bbox_px is not None:
            x0, y0, x1, y1 = sample.bbox_px
            self.keypoints.add(det.keypoints_px, np.nan_to_num(sample.keypoints_px), sample.keypoints_visible,
                               max(x1 - x0, y1 - y0))
        for name, ms in det.timings_ms.items():
            self.timings.setdefault(name, []).append(float(ms))

    def _parts(self, score: SegmentationScore) -> dict:
        kinds_conf, kinds = merge_classes(score.conf, self.category.classes)
        return {"per_part_iou": dict(zip(kinds, per_class_iou(kinds_conf))), "mean_part_iou": mean_iou(kinds_conf)}

    def summary(self) -> dict:
        out = {**self.keypoints.summary(), **self.classes.summary()}
        # The part kinds (issue 4's wheel, headlight, mirror, taillight, window, body): a left mirror
        # labelled right is still a mirror; the sides are scored by per_instance_iou.
        out.update(self._parts(self.classes))
        # Per car: which shapes the networks fail on (a body-coloured mirror, a silver headlight).
        out["per_part_area_ratio"] = {k: {"median": float(np.median(v)), "p25": float(np.percentile(v, 25)),
                                          "p75": float(np.percentile(v, 75)), "parts": len(v)}
                                      for k, v in sorted(self.area_ratios.items())}
        out["per_car"] = {car: {"samples": n, **self._parts(score)} for car, (score, n) in sorted(self.per_car.items())}
        out["per_instance_iou"] = dict(zip(self.category.instance_names, per_class_iou(self.instances.conf)))
        out["mean_instance_iou"] = mean_iou(self.instances.conf)
        out["timings_ms"] = {k: {"median": statistics.median(v), "p90": float(np.percentile(v, 90))}
                             for k, v in self.timings.items()}
        return out


def evaluate_set(data: str | Path, make_perception: Callable[[bool], Perception], fusion: str = "both",
                 limit: int | None = None, progress: bool = False) -> dict:
    """Score ``make_perception(fusion_on)`` on the set in ``data``; the JSON-ready result."""
    if fusion not in ("on", "off", "both"):
        raise ValueError(f"--fusion must be on, off or both, got {fusion!r}")
    ds = SyntheticSet(data)
    if limit is not None:
        if limit < 1:
            raise ValueError(f"--limit must be >= 1, got {limit!r}")
        ds = ds.subset(list(range(min(limit, len(ds)))))
    groups = sequences_of([ds.record(i) for i in range(len(ds))])
    modes = {"off": [False], "on": [True], "both": [False, True]}[fusion]
    by_fusion = {}
    for on in modes:
        t0 = time.perf_counter()
        scores = _Scores(ds.category)
        for group in groups:
            perception = make_perception(on)
            try:
                for frame, i in enumerate(group):
                    sample = ds[i]
                    stamp = float(ds.record(i).get("stamp_s", frame * FRAME_PERIOD_S))
                    scores.add(sample, perception.process(sample.image_rgb, stamp, frame))
            finally:
                perception.close()
        by_fusion["on" if on else "off"] = {**scores.summary(), "seconds": round(time.perf_counter() - t0, 3)}
        if progress:
            print(f"eval-perception: fusion {'on' if on else 'off'}: {len(ds)} images in "
                  f"{by_fusion['on' if on else 'off']['seconds']:.1f} s", file=sys.stderr)
    main = by_fusion["on" if fusion == "on" else "off"]
    n_seq = sum(1 for g in groups if "sequence" in ds.record(g[0]))
    return {"data": str(data), "samples": len(ds), "sequences": n_seq, "alpha": PCK_ALPHA,
            **{k: main[k] for k in ("pck", "mean_iou", "mean_part_iou", "pixel_accuracy", "per_class_iou", "per_part_iou",
                                    "per_keypoint_pck", "per_car", "per_part_area_ratio",
                                    "per_instance_iou", "mean_instance_iou", "timings_ms")},
            "by_fusion": by_fusion}


def cnn_factory(weights: str | Path | None = None, arch: str | None = None, threads: int | None = None,
                category=None) -> tuple[Callable[[bool], Perception], dict]:
    """A maker of CnnPerception (the networks loaded once) and what was loaded."""
    import dataclasses

    from perception.cnn import CnnPerception
    from perception.config import load_perception_config
    from perception.models.bundle import load_bundle

    config = load_perception_config()
    if arch is not None:
        config = dataclasses.replace(config, arch=arch)
    if threads is not None:
        config = dataclasses.replace(config, torch_threads=threads)
    folder = Path(weights) if weights is not None else config.weights_path()
    bundle = load_bundle(folder, config.arch)
    info = {"arch": config.arch, "weights": str(folder), "torch_threads": config.torch_threads,
            "networks": {n: net.source for n, net in (("keypoints", bundle.keypoints), ("car", bundle.car),
                                                       ("parts", bundle.parts))}}
    return (lambda on: CnnPerception(config, bundle, category=category, fusion=on)), info


def write_json(path: str | Path, result: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=1, default=float) + "\n")
    tmp.replace(path)
    return path


def eval_main(args) -> int:
    """``mavinspect eval-perception`` (options in app/cli/cli.py)."""
    ds = SyntheticSet(args.data)  # fail on a bad --data before loading networks
    factory, info = cnn_factory(args.weights, args.arch, args.threads, category=ds.category)
    result = evaluate_set(args.data, factory, fusion=args.fusion, limit=args.limit, progress=True)
    write_json(args.out, {**result, **info})
    fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    print(f"PCK@{PCK_ALPHA} {fmt(result['pck'])}, mean part IoU {fmt(result['mean_part_iou'])} (left/right "
          f"merged; {fmt(result['mean_iou'])} per class), pixel accuracy "
          f"{fmt(result['pixel_accuracy'])} over {result['samples']} images -> {args.out}", file=sys.stderr)
    ratios = ", ".join(f"{k} {v['median']:.2f}" for k, v in result["per_part_area_ratio"].items())
    print(f"  found parts' mask area / true area, median: {ratios}", file=sys.stderr)
    for car, v in result["per_car"].items():
        parts = ", ".join(f"{k} {fmt(x)}" for k, x in v["per_part_iou"].items())
        print(f"  {car:12s} mean part IoU {fmt(v['mean_part_iou'])} ({parts})", file=sys.stderr)
    return 0
