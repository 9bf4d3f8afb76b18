"""Benchmark of pose induction: axis protocol vs gravity-constrained similarity (sec. 5.3-5.4).

    python -m sitl.cars.bench_induction [--views 8] [--seed 0]

For each evaluation car (placed at a random heading) and several starting
views 4-10 m from it (the car in view), the drone's camera sees the keypoints
(``sitl.render.render.project_keypoints``, occlusion by ray casting) from the start
and after a sideways baseline along the camera's x axis. Pixel noise (Gaussian
sigma, px) is added, and the second view's odometry pose gets a relative error
(position and yaw noise plus the drift of the move, from ``OdometryConfig``
scaled by a factor). The keypoints seen in both views are triangulated
(``control.triangulation``), the template is aligned (both methods) and the
induced vantage poses are compared with the car's *true* vantage poses: PnP of
the template's desired views against the car's true keypoints, i.e. the pose
whose view of this car best matches the desired image. Rows "oracle" align
all 14 true keypoints without noise: the floor set by the car's shape
differing from the template's. ``near`` is the vantage of the side nearest the
start (the first one flown to); ``all`` pools the four sides.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from config import OdometryConfig, load_sim_config  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z, so3_log  # noqa: E402
from control.pnp import solve_pnp  # noqa: E402
from control.pose_induction import TemplateModel, induce_vantage_poses  # noqa: E402
from control.triangulation import triangulate  # noqa: E402

from sitl.cars.car import build_car, evaluation_car_names, load_car  # noqa: E402
from sitl.render.render import project_keypoints  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402

METHODS = ("similarity", "similarity+views", "axis")
NOISE_PX = (0.0, 1.0, 3.0)
ODOMETRY_FACTORS = (0.0, 1.0, 3.0)  # times the default OdometryConfig noise and drift
BASELINE_M = 1.0
MOVE_TIME_S = 2.0  # the sideways move's duration (drift accumulates over it)
SUCCESS_M, SUCCESS_DEG = 0.5, 10.0


@dataclass(frozen=True, eq=False)
class Observation:
    """Keypoints seen from the two views of a stereo initialisation (true poses)."""

    T_world_cam_a: Pose
    T_world_cam_b: Pose
    uv_a: np.ndarray
    uv_b: np.ndarray
    seen: np.ndarray  # (K,) visible in both views


def true_vantages(scene, template: TemplateModel) -> dict[str, Pose]:
    """The car's true vantage poses in the world: PnP of each desired view against its true keypoints."""
    p_world = scene.T_world_car.apply(scene.car.keypoint_array_car_m())
    out = {}
    for side, view in template.views.items():
        res = solve_pnp(template.camera, p_world[view.in_image], view.uv[view.in_image])
        out[side] = res.T_obj_cam
    return out


def start_view(scene, rng: np.random.Generator, tilt_rad: float, distance_m=(4.0, 10.0),
               height_m=(1.2, 3.0), yaw_jitter_rad: float = 0.15) -> Pose:
    """A camera pose ``distance_m`` from the car's centre at a random azimuth, facing it."""
    az = rng.uniform(-np.pi, np.pi)
    d, h = rng.uniform(*distance_m), rng.uniform(*height_m)
    c = scene.T_world_car.t
    pos = c + np.array([d * np.cos(az), d * np.sin(az), -h])
    yaw = np.arctan2(c[1] - pos[1], c[0] - pos[0]) + rng.uniform(-yaw_jitter_rad, yaw_jitter_rad)
    return T_world_cam(Pose(rot_z(yaw), pos), tilt_rad)


def observe(scene, T_a: Pose, baseline_m: float = BASELINE_M, data=None, depth_a=None,
            depth_b=None) -> Observation:
    """Keypoints from ``T_a`` and from ``baseline_m`` to its right (rendered depth when given)."""
    right = T_a.R[:, 0] * np.array([1.0, 1.0, 0.0])
    T_b = Pose(T_a.R, T_a.t + baseline_m * right / np.linalg.norm(right))
    if callable(depth_b):
        depth_b = depth_b(T_b)
    uv_a, vis_a = project_keypoints(scene, T_a, depth=depth_a, data=data)
    uv_b, vis_b = project_keypoints(scene, T_b, depth=depth_b, data=data)
    return Observation(T_a, T_b, uv_a, uv_b, vis_a & vis_b)


def odometry_error(rng: np.random.Generator, factor: float, cfg: OdometryConfig = OdometryConfig(),
                   move_time_s: float = MOVE_TIME_S) -> Pose:
    """A relative pose error between two odometry readings ``move_time_s`` apart (world frame)."""
    sig_p = factor * np.hypot(np.sqrt(2) * cfg.position_noise_m,
                              cfg.position_drift_m_per_sqrt_s * np.sqrt(move_time_s))
    sig_y = factor * np.radians(np.hypot(np.sqrt(2) * cfg.yaw_noise_deg,
                                         cfg.yaw_drift_deg_per_sqrt_s * np.sqrt(move_time_s)))
    return Pose(rot_z(rng.normal(0, sig_y)), rng.normal(0, sig_p, 3))


def reconstruct(camera: PinholeCamera, obs: Observation, names, noise_px: float, odo_factor: float,
                rng: np.random.Generator) -> tuple[dict[str, np.ndarray], list]:
    """Noisy pixels, the second view's odometry perturbed, triangulated: ``{name: point}``, and the
    views ``[(T_world_cam_odometry, {name: uv})]`` for ``induce_vantage_poses(views=...)``."""
    uv_a = np.where(obs.seen[:, None], obs.uv_a + rng.normal(0, noise_px, obs.uv_a.shape), np.nan)
    uv_b = np.where(obs.seen[:, None], obs.uv_b + rng.normal(0, noise_px, obs.uv_b.shape), np.nan)
    err = odometry_error(rng, odo_factor)
    T_b_odo = Pose(err.R @ obs.T_world_cam_b.R, err.R @ (obs.T_world_cam_b.t - obs.T_world_cam_a.t)
                   + obs.T_world_cam_a.t + err.t)
    points = triangulate(camera, obs.T_world_cam_a, T_b_odo, uv_a, uv_b).as_dict(names)
    views = [(T, {n: uv[i] for i, n in enumerate(names) if obs.seen[i]})
             for T, uv in ((obs.T_world_cam_a, uv_a), (T_b_odo, uv_b))]
    return points, views


def nearest_side(truth: dict[str, Pose], T_start: Pose) -> int:
    """Index of the vantage nearest the start view's camera."""
    return int(np.argmin([np.linalg.norm(T.t - T_start.t) for T in truth.values()]))


def pose_errors(induced: dict[str, Pose], true: dict[str, Pose]) -> tuple[np.ndarray, np.ndarray]:
    """Per side: position error (m) and rotation error (deg)."""
    pos = np.array([np.linalg.norm(induced[s].t - true[s].t) for s in true])
    rot = np.array([np.degrees(np.linalg.norm(so3_log(induced[s].R.T @ true[s].R))) for s in true])
    return pos, rot


def run(views_per_car: int = 8, seed: int = 0, cars=None) -> list[dict]:
    """Rows of the table: one per (method, noise, odometry factor)."""
    rng = np.random.default_rng(seed)
    cfg = load_sim_config()
    template = TemplateModel.load()
    camera = PinholeCamera.from_config(cfg.camera)
    tilt = np.radians(cfg.camera.tilt_deg)
    results: dict[tuple, list] = {}
    for name in evaluation_car_names() if cars is None else cars:
        car = build_car(load_car(name))
        scene = build_scene(car, (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)),
                            cfg.world, camera)
        data, truth = scene.make_data(), true_vantages(scene, template)
        oracle = dict(zip(template.keypoint_names, scene.T_world_car.apply(car.keypoint_array_car_m())))
        for method in METHODS[::2]:
            results.setdefault((f"{method} oracle", 0.0, 0.0), []).append(
                _one(oracle, None, template, method, rng, truth, None))
        for _ in range(views_per_car):
            obs = observe(scene, start_view(scene, rng, tilt), data=data)
            near = nearest_side(truth, obs.T_world_cam_a)
            for noise in NOISE_PX:
                for odo in ODOMETRY_FACTORS:
                    points, views = reconstruct(camera, obs, template.keypoint_names, noise, odo, rng)
                    for method in METHODS:
                        results.setdefault((method, noise, odo), []).append(
                            _one(points, views, template, method, rng, truth, near))
    return [_summary(k, v) for k, v in sorted(results.items(), key=lambda kv: (kv[0][0].split()[0], kv[0]))]


def _one(points, views, template, method, rng, truth, near):
    base, _, refine = method.split(" ")[0].partition("+")
    try:
        ind = induce_vantage_poses(points, template, method=base, rng=rng, views=views if refine else None)
    except ValueError:
        return None
    pos, rot = pose_errors(ind.vantage_T_world_cam, truth)
    return pos, rot, near


def _summary(key, trials) -> dict:
    method, noise, odo = key
    done = [t for t in trials if t is not None]
    pos = np.concatenate([t[0] for t in done]) if done else np.array([np.nan])
    rot = np.concatenate([t[1] for t in done]) if done else np.array([np.nan])
    ok = (pos <= SUCCESS_M) & (rot <= SUCCESS_DEG)
    near = np.array([t[0][t[2]] for t in done if t[2] is not None] or [np.nan])
    near_ok = np.array([t[0][t[2]] <= SUCCESS_M and t[1][t[2]] <= SUCCESS_DEG
                        for t in done if t[2] is not None] or [np.nan])
    return {"method": method, "noise_px": noise, "odometry_x": odo, "trials": len(trials),
            "failed_pct": 100.0 * (len(trials) - len(done)) / len(trials),
            "near_median_m": float(np.median(near)), "near_ok_pct": 100.0 * float(np.sum(near_ok)) / len(trials),
            "pos_median_m": float(np.median(pos)), "pos_p90_m": float(np.percentile(pos, 90)),
            "rot_median_deg": float(np.median(rot)), "rot_p90_deg": float(np.percentile(rot, 90)),
            "within_pct": 100.0 * float(ok.sum()) / (4 * len(trials))}


def format_table(rows: list[dict]) -> str:
    ok = f"ok{SUCCESS_M:g}m{SUCCESS_DEG:g}d%"
    head = (f"{'method':<18}{'noise_px':>9}{'odo_x':>6}{'trials':>7}{'failed%':>8}{'near_med_m':>11}"
            f"{'near_' + ok:>16}{'all_med_m':>10}{'all_p90_m':>10}{'rot_med_deg':>12}{'rot_p90_deg':>12}"
            f"{'all_' + ok:>15}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['method']:<18}{r['noise_px']:>9.1f}{r['odometry_x']:>6.1f}{r['trials']:>7d}"
                     f"{r['failed_pct']:>8.1f}{r['near_median_m']:>11.3f}{r['near_ok_pct']:>16.1f}"
                     f"{r['pos_median_m']:>10.3f}{r['pos_p90_m']:>10.3f}{r['rot_median_deg']:>12.2f}"
                     f"{r['rot_p90_deg']:>12.2f}{r['within_pct']:>15.1f}")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=8, help="starting views per car")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(format_table(run(args.views, args.seed)))


if __name__ == "__main__":
    main()
