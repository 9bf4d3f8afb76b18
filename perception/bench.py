"""``mavinspect bench perception``: milliseconds per perception iteration, lite and paper in one run.

One iteration is ``CnnPerception.process`` on one camera frame: stage-1 car
segmentation, crop, stage-2 parts, keypoints, optical flow, fusion and instance
resolution (``timings_ms`` names each). Frames are a seeded synthetic scene (a
textured background and a car-like blob) moving two pixels per frame, so that the flow
and the fusion do real work. Both archs run in the same process, one after the other,
with the same ``torch.set_num_threads``. ``backends`` (``--backends torch onnxruntime``) times several
inference backends (perception/backends.py) of each arch on the same frames, interleaved: frame i
goes through every backend before frame i + 1 (the order alternating frame to frame), so a load that
comes and goes on a shared machine weighs on all alike; ``{arch}.by_backend`` holds each one's
timings, ``{arch}`` itself the first one's.

Trained weights are used where ``config/perception.yaml``'s ``weights_dir`` has them;
otherwise the networks are untrained (``"weights": "random"`` in the output), and the
stage-1 classifier's car bias is raised so that the whole frame reads as car and every
stage runs (an untrained net finds no car, and the cascade would stop after stage 1).
Timings, not accuracy, are what random weights measure.

``median_ms``/``p90_ms`` are wall-clock; ``cpu_median_ms`` is the process's CPU time per
iteration (all its threads): on a CPU shared with other work it shows what the
iteration costs, where the wall clock also shows the waiting. ``load_avg_start``/``_end``
record how busy the machine was.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from config.category import load_category

from .cnn import CnnPerception
from .config import PerceptionConfig, load_perception_config
from .models.bundle import MissingWeightsError, NetworkBundle, load_bundle, random_bundle
from .models.common import count_parameters


def bench_perception(out_path: str | Path | None = None, config: PerceptionConfig | None = None,
                     iterations: dict[str, int] | None = None, camera_wh: tuple[int, int] = (640, 480),
                     warmup: int = 2, fusion: bool = True, seed: int = 0, data: str | Path | None = None,
                     backends: tuple[str, ...] | None = None) -> dict:
    """Time ``iterations[arch]`` frames per arch (default lite 30, paper 3); write JSON to ``out_path``.

    ``backends``: the inference backends to interleave (None: the config's ``backend`` alone).

    ``data``: a synthetic set whose images (in order, resized to ``camera_wh``) are the frames;
    None: :func:`synthetic_frames`."""
    config = config or load_perception_config()
    iterations = iterations or {"lite": 30, "paper": 3}
    category = load_category(config.category_file)
    count = warmup + max(iterations.values())
    frames = synthetic_frames(camera_wh, count, seed) if data is None else dataset_frames(data, camera_wh, count)
    backends = tuple(backends or (config.backend,))
    result = {"camera_px": list(camera_wh), "torch_threads": config.torch_threads, "backends": list(backends),
              "fusion": fusion,
              "frames": "synthetic" if data is None else str(data),
              "fusion_size_px": list(config.fusion.size_px), "machine": _machine(), "load_avg_start": _load()}
    for arch, n in iterations.items():
        bundle = _bundle(config, arch, category, seed)
        perceptions = {b: CnnPerception(replace(config, arch=arch, backend=b), bundle, category, fusion=fusion)
                       for b in backends}
        timings = _time(perceptions, frames, warmup if arch == "lite" else min(warmup, 1), n)
        result[arch] = timings[backends[0]] | {"weights": bundle.weights, "networks": _describe(bundle)}
        if len(backends) > 1:
            result[arch]["by_backend"] = timings
        for perception in perceptions.values():
            perception.close()
        del perceptions, bundle
    result["load_avg_end"] = _load()
    weights = {result[a]["weights"] for a in iterations}
    result["weights"] = weights.pop() if len(weights) == 1 else "mixed"
    if "lite" in result and "paper" in result:
        result["paper_over_lite"] = result["paper"]["median_ms"] / result["lite"]["median_ms"]
    if out_path is not None:
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        Path(out_path).write_text(json.dumps(result, indent=2) + "\n")
    return result


def synthetic_frames(camera_wh: tuple[int, int], count: int, seed: int) -> list[np.ndarray]:
    """``count`` RGB frames of a textured scene with a dark blob, panning 2 px per frame."""
    w, h = camera_wh
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.random((h + 2 * count + 8, w + 2 * count + 8, 3)).astype(np.float32), (0, 0), 3.0)
    big = cv2.normalize(big, None, 40, 220, cv2.NORM_MINMAX).astype(np.uint8)
    cv2.ellipse(big, (big.shape[1] // 2, big.shape[0] // 2), (w // 4, h // 6), 0, 0, 360, (30, 30, 60), -1)
    return [np.ascontiguousarray(big[i:i + h, 2 * i:2 * i + w]) for i in range(count)]


def dataset_frames(data: str | Path, camera_wh: tuple[int, int], count: int) -> list[np.ndarray]:
    """The first ``count`` images of a synthetic set (cycled if it has fewer), resized to ``camera_wh``."""
    from .datasets.synthetic import SyntheticSet

    ds = SyntheticSet(data)
    if len(ds) == 0:
        raise ValueError(f"--data {data}: the set has no images")
    return [cv2.resize(ds[i % len(ds)].image_rgb, camera_wh, interpolation=cv2.INTER_LINEAR) for i in range(count)]


def _bundle(config: PerceptionConfig, arch: str, category, seed: int) -> NetworkBundle:
    try:
        return load_bundle(config.weights_path(arch), arch)
    except MissingWeightsError:
        bundle = random_bundle(arch, category.keypoint_names, category.classes, seed)
        _car_everywhere(bundle.car.model)
        return bundle


def _car_everywhere(model: nn.Module) -> None:
    """Raise the car logit of an untrained stage-1 net's classifier so that every pixel reads as car."""
    classifier = [m for m in model.modules() if isinstance(m, nn.Conv2d)][-1]
    with torch.no_grad():
        classifier.bias[1:] += 50.0


def _time(perceptions: dict[str, CnnPerception], frames: list[np.ndarray], warmup: int, n: int) -> dict[str, dict]:
    """Per backend, the timings of ``n`` frames after ``warmup``; each frame through every backend in turn."""
    totals, cpu, stages = ({b: [] for b in perceptions}, {b: [] for b in perceptions}, {b: {} for b in perceptions})
    order = list(perceptions)
    for i, frame in enumerate(frames[:warmup + n]):
        for b in order if i % 2 == 0 else order[::-1]:
            c0 = time.process_time()
            d = perceptions[b].process(frame, i / 30.0, i)
            if i < warmup:
                continue
            cpu[b].append(1e3 * (time.process_time() - c0))
            totals[b].append(d.timings_ms["total"])
            for name, ms in d.timings_ms.items():
                stages[b].setdefault(name, []).append(ms)
    return {b: {"iterations": n, "warmup": warmup, **_stats(totals[b]), "cpu_median_ms": float(np.median(cpu[b])),
                "stages": {k: _stats(v) for k, v in stages[b].items() if k != "total"}} for b in perceptions}


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms, float)
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "min_ms": float(a.min())}


def _describe(bundle: NetworkBundle) -> dict:
    return {name: {"input_px": list(net.input_size), "parameters": count_parameters(net.model), "source": net.source}
            for name, net in (("keypoints", bundle.keypoints), ("car_segmenter", bundle.car),
                              ("part_segmenter", bundle.parts))}


def _machine() -> dict:
    return {"cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "torch": torch.__version__, "opencv": cv2.__version__}


def _load() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def bench_main(args) -> int:
    """CLI handler of ``mavinspect bench perception``."""
    config = load_perception_config(args.config)
    if args.threads is not None:
        config = replace(config, torch_threads=args.threads)
    iterations = {a: n for a, n in (("lite", args.iterations), ("paper", args.paper_iterations)) if n > 0}
    if not iterations:
        raise ValueError("--iterations and --paper-iterations are both 0: nothing to time")
    t0 = time.perf_counter()
    backends = tuple(getattr(args, "backends", None) or (config.backend,))
    result = bench_perception(args.out, config, iterations, fusion=not args.no_fusion, seed=args.seed,
                              data=getattr(args, "data", None), backends=backends)
    for arch in iterations:
        for backend, r in result[arch].get("by_backend", {backends[0]: result[arch]}).items():
            stages = ", ".join(f"{k} {v['median_ms']:.1f}" for k, v in r["stages"].items())
            label = arch if len(backends) == 1 else f"{arch} ({backend})"
            print(f"{label}: median {r['median_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms over "
                  f"{r['iterations']} ({result[arch]['weights']} weights; {stages})")
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s; threads {config.torch_threads})")
    return 0
