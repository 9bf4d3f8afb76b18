"""Benchmark of the template library (control/template_library.py) on exact keypoints.

    python -m app.evaluation.bench_templates [--random-cars 48] [--seed 1000] [--templates car_template,sedan,...]

For each car (the ``--random-cars N --seed S`` cars of ``mavinspect eval``, app/evaluation/eval_cars.py, and the 13
shipped ones), three first-induction keypoint sets as the drone sees them from a start in front, on
the left and behind (the car's TRUE keypoints, car frame, no noise) are fitted by the similarity fit
to the sedan template alone and to the library (the best member kept); the placement is scored by the
mean distance of all 14 placed keypoints to the car's. It isolates the cause that no noise or flight
adds: how far a template of other proportions misplaces the parts it was not fitted on.

Session 15 (``python -m app.evaluation.bench_templates``, 61 cars x 3 sets): the sedan template alone mean 0.374 m,
p90 0.668, worst 1.502, 33 sets over 0.5 m; the six-member library mean 0.196 m, p90 0.364, worst 0.718,
6 over 0.5 m (the vans: alone 0.6-1.5 m with 2-4 of 7 keypoints explained, library 0.16-0.53 m).
"""

from __future__ import annotations

import argparse

import numpy as np

from control.pose_induction import induce_vantage_poses
from control.template_library import DEFAULT_TEMPLATE, fit_library, load_template

from sitl.cars.car import build_car, load_car, shipped_car_names

from app.evaluation.eval_cars import random_cars

SETS = {
    "front": ("headlight_l", "headlight_r", "mirror_l", "mirror_r", "wheel_rf", "windshield_ul", "windshield_ur"),
    "left": ("wheel_lf", "wheel_lb", "mirror_l", "headlight_l", "taillight_l", "windshield_ul", "rearwindow_ul"),
    "back": ("taillight_l", "taillight_r", "rearwindow_ul", "rearwindow_ur", "wheel_lb", "mirror_l", "mirror_r"),
}
LIBRARY = (DEFAULT_TEMPLATE, "sedan", "hatchback", "suv", "van", "pickup")


def placement_error_m(induction, truth: dict) -> float:
    """Mean distance of the placed template's keypoints to the car's (all of them)."""
    kp = induction.template.keypoints
    return float(np.mean([np.linalg.norm(induction.template_to_world(kp[n]) - truth[n]) for n in truth]))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random-cars", type=int, default=48)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--templates", default=",".join(LIBRARY), help="the library's members, comma-separated")
    args = ap.parse_args(argv)
    members = tuple(args.templates.split(","))
    cars = random_cars(args.random_cars, args.seed)  # as `mavinspect eval --random-cars` draws them
    cars += [(name, load_car(name)) for name in shipped_car_names()]
    errors = {"alone": [], "library": []}
    for name, spec in cars:
        truth = build_car(spec).keypoints_car_m
        row = []
        for side, names in SETS.items():
            points = {n: np.asarray(truth[n], float) for n in names}
            alone = induce_vantage_poses(points, load_template(DEFAULT_TEMPLATE), method="similarity")
            lib = fit_library(induce_vantage_poses, points, members, method="similarity")
            ea, el = placement_error_m(alone, truth), placement_error_m(lib, truth)
            errors["alone"].append(ea)
            errors["library"].append(el)
            row.append(f"{side}: {sum(alone.inliers.values())}/7 {ea:.2f} -> {lib.template.name} "
                       f"{sum(lib.inliers.values())}/7 {el:.2f}")
        print(f"{name:32s} " + "  ".join(row))
    for k, v in errors.items():
        v = np.array(v)
        print(f"{k:8s} mean {v.mean():.3f} m  p90 {np.percentile(v, 90):.3f}  worst {v.max():.3f}  "
              f"over 0.5 m: {int(np.sum(v > 0.5))} of {len(v)}")


if __name__ == "__main__":
    main()
