"""The template model, its desired views by PnP, and pose induction on rendered evaluation cars."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

from config import ConfigError, config_path, load_sim_config  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z  # noqa: E402
from control.pose_induction import (SIDES, TEMPLATE_PATH, TemplateModel, induce_vantage_poses,  # noqa: E402
                                    template_vantage_poses)
from sitl.cars.bench_induction import observe, pose_errors, reconstruct, true_vantages  # noqa: E402
from sitl.cars.car import build_car, load_car  # noqa: E402
from sitl.cars.export_template import template_document  # noqa: E402
from sitl.render.render import SceneRenderer  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402

CFG = load_sim_config()
CAMERA = PinholeCamera.from_config(CFG.camera)
TILT = np.radians(CFG.camera.tilt_deg)
CAR_POSE = (3.0, -2.0, 0.5)  # north, east, yaw of the car in the world


@pytest.fixture(scope="module")
def template():
    return TemplateModel.load()


def test_template_file_holds_keypoints_hull_and_four_views(template):
    assert len(template.keypoint_names) == 14 and template.keypoints_m.shape == (14, 3)
    assert set(template.views) == set(SIDES)
    assert template.hull_points_m.shape[1] == 3 and len(template.hull_points_m) > 8
    seen = {s: {n for n, v in zip(template.keypoint_names, view.visible) if v}
            for s, view in template.views.items()}
    assert {"headlight_l", "headlight_r"} <= seen["front"] and {"taillight_l", "taillight_r"} <= seen["back"]
    assert {"wheel_lf", "wheel_lb"} <= seen["left"] and {"wheel_rf", "wheel_rb"} <= seen["right"]
    assert not seen["left"] & {"wheel_rf", "wheel_rb"}


def test_shipped_template_matches_a_fresh_export():
    fresh = template_document()
    shipped = yaml.safe_load(TEMPLATE_PATH.read_text())
    assert fresh["camera"] == shipped["camera"]
    for side in SIDES:
        f, s = fresh["views"][side], shipped["views"][side]
        assert f["visible"] == s["visible"] and set(f["keypoints_px"]) == set(s["keypoints_px"])
        for name, uv in f["keypoints_px"].items():
            np.testing.assert_allclose(uv, s["keypoints_px"][name], atol=1e-5)


@pytest.mark.parametrize("style", ["van", "pickup"])
def test_shipped_library_members_match_a_fresh_export(style):
    from sitl.cars.car_random import style_mid_car

    fresh = template_document(spec=style_mid_car(style), source="")
    shipped = yaml.safe_load(config_path(f"templates/{style}.yaml").read_text())
    np.testing.assert_allclose([fresh["keypoints_m"][n] for n in sorted(fresh["keypoints_m"])],
                               [shipped["keypoints_m"][n] for n in sorted(shipped["keypoints_m"])], atol=1e-5)
    for side in SIDES:
        f, s = fresh["views"][side], shipped["views"][side]
        assert f["visible"] == s["visible"] and set(f["keypoints_px"]) == set(s["keypoints_px"])


def test_pnp_recovers_the_rendered_vantage_poses(template):
    for side, T in template_vantage_poses(template).items():
        truth = template.views[side].T_template_cam_rendered
        assert np.linalg.norm(T.t - truth.t) < 1e-3
        assert np.degrees(np.arccos(np.clip((np.trace(T.R.T @ truth.R) - 1) / 2, -1, 1))) < 0.1
        # the vantage looks at its side: the side's centre projects near the image centre
        uv, _ = template.camera.project(T.inverse().apply(np.array([0.0, 0.0, -0.7])))
        assert abs(uv[0, 0] - template.camera.cx) < 5


def test_bad_template_file_names_the_key(tmp_path):
    doc = yaml.safe_load(TEMPLATE_PATH.read_text())
    doc["views"]["top"] = doc["views"]["front"]
    bad = tmp_path / "t.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="views.top"):
        TemplateModel.load(bad)
    del doc["views"]["top"]
    doc["views"]["front"]["keypoints_px"]["spoiler"] = [1.0, 2.0]
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="keypoints_px.spoiler"):
        TemplateModel.load(bad)


def start_view(scene, azimuth_car_deg, distance_m=6.5, height_m=1.8) -> Pose:
    """A camera ``distance_m`` from the car's centre at an azimuth in the car's frame, facing it."""
    c = scene.T_world_car
    a = np.radians(azimuth_car_deg) + c.yaw
    pos = c.t + [distance_m * np.cos(a), distance_m * np.sin(a), -height_m]
    return T_world_cam(Pose(rot_z(np.arctan2(c.t[1] - pos[1], c.t[0] - pos[0])), pos), TILT)


@pytest.fixture(scope="module")
def rendered():
    """Per car: (scene, true vantages, a function from a start view to its rendered stereo observation)."""
    out, renderers = {}, []
    for name in ("coupe", "sedan_b", "pickup_a", "sedan"):
        scene = build_scene(build_car(load_car(name)), CAR_POSE, CFG.world, CAMERA)
        r, data = SceneRenderer(scene), scene.make_data()
        renderers.append(r)

        def obs(T, r=r, data=data, scene=scene):
            depth = lambda T_: r.render(data, T_, what=("depth",)).depth  # noqa: E731
            return observe(scene, T, depth_a=depth(T), depth_b=depth)
        out[name] = (scene, true_vantages(scene, TemplateModel.load()), obs)
    yield out
    for r in renderers:
        r.close()


@pytest.mark.parametrize("car,azimuth_deg,side", [("coupe", 30, "front"), ("sedan_b", 120, "right"),
                                                  ("pickup_a", -45, "front"), ("sedan", 120, "right")])
def test_induced_vantage_of_the_seen_side_is_near_the_true_one(rendered, template, car, azimuth_deg, side):
    scene, truth, observe_from = rendered[car]
    obs = observe_from(start_view(scene, azimuth_deg))
    rng = np.random.default_rng(0)
    points, _ = reconstruct(CAMERA, obs, template.keypoint_names, noise_px=1.0, odo_factor=1.0, rng=rng)
    assert len(points) >= 4
    for method, far_m in (("similarity", 1.6), ("axis", 2.2)):
        ind = induce_vantage_poses(points, template, method=method, rng=np.random.default_rng(1))
        pos, rot = pose_errors(ind.vantage_T_world_cam, truth)
        assert pos.max() < far_m and rot.max() < 10.0, (method, pos, rot)  # the far sides: lever arm
        if method == "similarity":
            i = list(truth).index(side)
            assert pos[i] < 0.5 and rot[i] < 10.0, (pos, rot)
            assert ind.residual_m < 0.3 and sum(ind.inliers.values()) > len(points) / 2


def test_more_of_the_car_seen_gives_a_better_induction(rendered, template):
    scene, truth, observe_from = rendered["coupe"]
    rng = np.random.default_rng(2)
    first, _ = reconstruct(CAMERA, observe_from(start_view(scene, 30)), template.keypoint_names, 0.0, 0.0, rng)
    later, _ = reconstruct(CAMERA, observe_from(start_view(scene, -135)), template.keypoint_names, 0.0, 0.0, rng)
    err_first = pose_errors(induce_vantage_poses(first, template).vantage_T_world_cam, truth)[0]
    err_both = pose_errors(induce_vantage_poses({**first, **later}, template).vantage_T_world_cam, truth)[0]
    assert err_both.max() < err_first.max() and err_both.max() < 0.5


def test_hull_and_template_placement(rendered, template):
    scene, _, _ = rendered["sedan_b"]
    p_world = scene.T_world_car.apply(scene.car.keypoint_array_car_m())
    ind = induce_vantage_poses(dict(zip(template.keypoint_names, p_world)), template)
    np.testing.assert_allclose(ind.hull_world_m, ind.template_to_world(template.hull_points_m))
    assert abs(ind.scale - 1.0) < 0.05 and abs(np.degrees(ind.T_world_template.yaw - CAR_POSE[2])) < 1.0
    # the true car's keypoints lie close to the placed template hull (a similar sedan)
    from scipy.spatial import Delaunay
    inside = Delaunay(ind.hull_world_m).find_simplex(p_world[:4]) >= 0  # the wheel centres
    assert inside.sum() >= 2


def test_bad_requests_are_errors(template):
    with pytest.raises(ValueError, match="unknown keypoints"):
        induce_vantage_poses({"spoiler": np.zeros(3)}, template)
    with pytest.raises(ValueError, match="method"):
        induce_vantage_poses({n: template.keypoints[n] for n in ("wheel_lf", "wheel_rf")}, template,
                             method="magic")
    with pytest.raises(ValueError, match="no axis rule"):
        induce_vantage_poses({n: template.keypoints[n] for n in ("mirror_l", "wheel_rb")}, template,
                             method="axis")
