"""Re-estimation in flight: sighting tracks, refinement from all views, parallax weights, the mission's use."""

from __future__ import annotations

import numpy as np
import pytest

from control.geometry import PinholeCamera, Pose, R_body_cam, rot_z
from control.pose_induction import TemplateModel, induce_vantage_poses
from control.triangulation import triangulate, triangulate_views
from mission.reestimate import KeypointTracks, parallax_weights, quality_of, refine_points
from sitl.cars.car import build_car, load_car

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)
TILT = np.radians(15.0)
T_WORLD_CAR = Pose(rot_z(0.3), np.array([2.0, -1.0, 0.0]))
SIDE = ("wheel_rf", "wheel_rb", "mirror_r")  # what a start straight abeam on the right sees


@pytest.fixture(scope="module")
def template():
    return TemplateModel.load()


def abeam_camera(along_m: float, range_m: float, height_m: float = 2.5) -> Pose:
    """A camera on the car's right at ``along_m`` (car x) and ``range_m`` out, looking at the car (-y)."""
    p = T_WORLD_CAR.apply(np.array([along_m, range_m, -height_m]))
    yaw = T_WORLD_CAR.yaw - np.pi / 2
    return Pose(rot_z(yaw) @ R_body_cam(TILT), p)


def noisy(T: Pose, rng) -> Pose:
    """The simulator's default odometry noise: 0.02 m per axis, 0.3 deg of yaw."""
    return Pose(rot_z(np.radians(rng.normal(0.0, 0.3))) @ T.R, T.t + rng.normal(0.0, 0.02, 3))


def uv_of(T: Pose, X) -> np.ndarray:
    return CAM.project(T.inverse().apply(np.atleast_2d(X)))[0]


def fly(car_name: str, seed: int):
    """Stereo pair (0.6 m) then 24 views over 3 m along the side, nearing from 6 m to 4 m."""
    rng = np.random.default_rng(seed)
    car = build_car(load_car(car_name))
    truth = {n: T_WORLD_CAR.apply(np.asarray(car.keypoints_car_m[n], float)) for n in SIDE}
    stereo = [abeam_camera(0.0, 6.0), abeam_camera(0.6, 6.0)]
    later = [abeam_camera(a, r) for a, r in zip(np.linspace(0.8, 3.0, 24), np.linspace(6.0, 4.0, 24))]
    poses = [noisy(T, rng) for T in stereo + later]
    uv = {n: np.vstack([uv_of(T, truth[n]) for T in stereo + later]) + rng.normal(0, 0.5, (26, 2))
          for n in SIDE}
    return truth, poses, uv


def test_tracks_thin_by_camera_motion_keep_the_newest_and_see_each_frame_once():
    tracks = KeypointTracks(spacing_m=0.5, max_views=3)
    T = [Pose(np.eye(3), np.array([x, 0.0, 0.0])) for x in (0.0, 0.2, 0.6, 1.2, 1.8)]
    kept = [tracks.add("wheel_rf", (10.0, 20.0), t, i) for i, t in enumerate(T)]
    assert kept == [True, False, True, True, True]
    Ts, uv = tracks.views("wheel_rf")
    assert [t.t[0] for t in Ts] == [0.6, 1.2, 1.8] and uv.shape == (3, 2)
    assert not tracks.add("wheel_rf", (np.nan, 1.0), Pose(np.eye(3), np.array([5.0, 0, 0])), 9)
    tracks.add_frame(7, ["mirror_r"], [(1.0, 2.0)], T[0], 0.0)
    tracks.add_frame(7, ["mirror_r"], [(1.0, 2.0)], T[4], 0.1)  # the same frame again: ignored
    assert len(tracks.views("mirror_r")[0]) == 1 and tracks.views("nothing")[1].shape == (0, 2)


def test_a_keypoints_views_are_solved_again_only_when_its_sightings_changed():
    tracks, calls = KeypointTracks(spacing_m=0.5, max_views=2), []

    def solve(poses, uv):
        calls.append([p.t[0] for p in poses])
        return len(calls)

    at = [Pose(np.eye(3), np.array([x, 0.0, 0.0])) for x in (0.0, 1.0, 2.0)]
    tracks.add("wheel_rf", (1.0, 2.0), at[0], 0.0)
    tracks.add("wheel_rf", (1.0, 2.0), at[1], 0.1)
    assert tracks.triangulated("wheel_rf", solve) == tracks.triangulated("wheel_rf", solve) == 1
    assert not tracks.add("wheel_rf", (1.0, 2.0), at[1], 0.2)  # too near a kept one: nothing changed
    assert tracks.triangulated("wheel_rf", solve) == 1
    tracks.add("wheel_rf", (1.0, 2.0), at[2], 0.3)  # a new view (the oldest drops out): solved again
    assert tracks.triangulated("wheel_rf", solve) == 2 and calls == [[0.0, 1.0], [1.0, 2.0]]
    assert tracks.triangulated("mirror_l", solve) == 3 and calls[-1] == []  # each keypoint has its own


@pytest.mark.parametrize("car", ["suv_b", "coupe"])
def test_refined_points_place_the_template_better_than_the_first_stereo_pair(template, car):
    before, after = [], []
    for seed in range(6):
        truth, poses, uv = fly(car, seed)
        tri = triangulate(CAM, poses[0], poses[1], np.vstack([uv[n][0] for n in SIDE]),
                          np.vstack([uv[n][1] for n in SIDE]), max_reprojection_px=50)
        first = {n: tri.points_world[i] for i, n in enumerate(SIDE)}
        tracks = KeypointTracks(spacing_m=0.15, max_views=60)
        for i, T in enumerate(poses):
            tracks.add_frame(i, SIDE, [uv[n][i] for n in SIDE], T, 0.1 * i)
        tracks.quality.update({n: float(tri.parallax_deg[i]) for i, n in enumerate(SIDE)})
        refined = refine_points(tracks, first, CAM, triangulate_views, min_views=3,
                                min_parallax_deg=6.0, gain=1.2)
        assert set(refined) == set(SIDE)
        assert all(q > 1.2 * tracks.quality[n] for n, (_, q) in refined.items())
        for points, out in ((first, before), (dict((n, p) for n, (p, _) in refined.items()), after)):
            err = max(np.linalg.norm(points[n] - truth[n]) for n in SIDE)
            ind = induce_vantage_poses(points, template, rng=np.random.default_rng(seed))
            out.append((err, np.linalg.norm(ind.T_world_template.t[:2] - T_WORLD_CAR.t[:2])))
    before, after = np.array(before), np.array(after)
    assert np.median(after[:, 0]) < 0.35 * np.median(before[:, 0])  # keypoint error
    assert after[:, 0].max() < 0.25
    assert np.median(after[:, 1]) < np.median(before[:, 1])  # the car's placement


def test_refinement_keeps_a_point_whose_new_views_add_no_quality():
    truth, poses, uv = fly("suv_b", 0)
    tracks = KeypointTracks(spacing_m=0.15, max_views=60)
    for i, T in enumerate(poses[:4]):
        tracks.add_frame(i, SIDE, [uv[n][i] for n in SIDE], T, 0.1 * i)
    tracks.quality.update({n: 1e3 for n in SIDE})  # already better than anything four views give
    assert refine_points(tracks, dict(truth), CAM, triangulate_views, 3, 0.0, 1.2) == {}
    tracks.quality.clear()
    assert refine_points(tracks, {"wheel_rf": truth["wheel_rf"]}, CAM, triangulate_views, 5, 0.0, 1.2) == {}


def test_parallax_weights_and_quality():
    assert parallax_weights(["a"], {"a": 5.0}, 0.0) is None
    w = parallax_weights(["a", "b", "c"], {"a": 5.0, "b": 40.0}, 20.0)
    assert w == {"a": pytest.approx(1 / 16), "b": 1.0, "c": 1.0}
    assert quality_of(10.0, 2) == 10.0 and quality_of(10.0, 8) == pytest.approx(20.0)


def test_induction_weights_let_good_points_outvote_a_bad_one(template):
    car_kp = template.keypoints
    names = ["wheel_rf", "wheel_rb", "mirror_r", "wheel_lf"]
    points = {n: T_WORLD_CAR.apply(np.asarray(car_kp[n], float)) for n in names}
    points["mirror_r"] = points["mirror_r"] + np.array([0.0, 0.0, -0.25])  # within RANSAC's 0.3 m
    plain = induce_vantage_poses(points, template, rng=np.random.default_rng(0))
    weighted = induce_vantage_poses(points, template, rng=np.random.default_rng(0),
                                    weights={"mirror_r": 1e-3})
    err = [np.linalg.norm(i.T_world_template.t - T_WORLD_CAR.t) for i in (plain, weighted)]
    assert err[1] < 0.01 < err[0]


# --- the mission's use of it (kinematic bench of tests/mission_bench.py) ----------------


class ViewsDouble:
    """A triangulate_views double: the scene's car centre, parallax growing with the views' spread."""

    def __init__(self):
        self.calls = []

    def __call__(self, camera, Ts, uv):
        from types import SimpleNamespace
        from mission_bench import T_WORLD_CAR
        self.calls.append(len(Ts))
        spread = max(np.linalg.norm(a.t - b.t) for a in Ts for b in Ts)
        return SimpleNamespace(point_world=T_WORLD_CAR.t.copy(), ok=True, n_views=len(Ts),
                               parallax_deg=10.0 * spread)


def bench_with_views(**induction):
    import dataclasses
    from mission_bench import Bench, Doubles
    doubles, views = Doubles(), ViewsDouble()
    controllers = doubles.controllers
    doubles.controllers = lambda: dataclasses.replace(controllers(), triangulate_views=views)
    return Bench(doubles=doubles, induction=induction), views


def test_the_mission_refines_its_keypoints_from_their_sightings_and_reinduces():
    b, views = bench_with_views(refine_every_s=1.0, refine_spacing_m=0.1, refine_min_views=3,
                                reestimate_min_parallax_deg=0.0)
    b.run_to_state("SIDE_PBVS")
    first = set(b.doubles.induce_calls[0]["points"])
    b.run_until(lambda o: any(e.kind == "reinduced" for e in o.events), max_s=60.0)
    event = b.events("reinduced")[0]
    assert event.data["refined"] and set(event.data["refined"]) <= first and event.data["added"] == []
    assert min(views.calls) >= 3  # only keypoints with three sightings or more were solved
    tracks = b.mission.car.tracks
    assert all(tracks.quality[n] > 0 for n in event.data["refined"])
    assert b.doubles.induce_calls[-1]["weights"] is None  # weight_parallax_deg 0: no weights


def test_refinement_is_off_without_a_period_and_weights_follow_the_quality():
    b, views = bench_with_views(refine_every_s=0.0)
    b.run_to_state("PART_IBVS", max_s=120.0)
    b.run_until(lambda o: b.time_s > 40.0, max_s=60.0)
    assert views.calls == [] and not any(e.data.get("refined") for e in b.events("reinduced"))
    b, _ = bench_with_views(weight_parallax_deg=20.0)
    b.run_to_state("SIDE_PBVS")
    w = b.doubles.induce_calls[0]["weights"]
    assert w is not None and set(w) == set(b.doubles.induce_calls[0]["points"])
    assert all(0.0 < v <= 1.0 for v in w.values())
