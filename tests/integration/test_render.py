"""Scene and renderer: labels, depth and keypoints agree with the geometry and with each other."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from config import SimConfig, WorldConfig  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z  # noqa: E402
from sitl.cars.car import build_car, load_car  # noqa: E402
from sitl.render.render import SceneRenderer, keypoints_in_camera, project_keypoints, raycast_pixels  # noqa: E402
from sitl.render.scene import Lighting, build_scene, random_lighting  # noqa: E402
from sitl.render.snapshot import write_snapshot  # noqa: E402

CAM = PinholeCamera.from_intrinsics(320, 320, 320, 240, 640, 480)
# fx != fy and an off-centre principal point: MuJoCo's focalpixel/principalpixel must honour both
ODD_CAM = PinholeCamera.from_intrinsics(410, 350, 301.5, 262.25, 600, 440)
CARS = ["template", "van_a", "pickup_b", "hatchback_a"]
# (north, east, down, tilt_deg): drone positions around a car at the origin, looking at it
VIEWS = [(-6.0, 0.0, -1.5, 10), (0.0, -5.5, -1.2, 8), (4.5, 3.5, -2.5, 22), (-3.5, 4.0, -3.0, 30),
         (3.0, -2.6, -1.0, 5), (6.5, -0.5, -1.8, 12)]


def look_at(n, e, d, tilt_deg, yaw_offset_rad=0.0) -> Pose:
    yaw = np.arctan2(-e, -n) + yaw_offset_rad
    return T_world_cam(Pose(rot_z(yaw), (n, e, d)), np.radians(tilt_deg))


@pytest.fixture(scope="module")
def rig():
    """(scene, renderer, data) per car, built once."""
    out = {}
    for name in CARS:
        scene = build_scene(build_car(load_car(name)), (0.0, 0.0, 0.0), WorldConfig(), CAM)
        out[name] = (scene, SceneRenderer(scene), scene.make_data())
    yield out
    for _, r, _ in out.values():
        r.close()


@pytest.fixture(scope="module")
def frames(rig):
    """Every (car, view) rendered once: (scene, T_world_cam, frame, uv, visible)."""
    out = []
    for name, (scene, renderer, data) in rig.items():
        for view in VIEWS:
            T = look_at(*view)
            f = renderer.render(data, T)
            uv, vis = project_keypoints(scene, T, depth=f.depth)
            out.append((name, scene, T, f, uv, vis))
    return out


def test_frame_types_and_shapes(frames):
    _, _, _, f, _, _ = frames[0]
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.labels.shape == (480, 640) and f.labels.dtype == np.uint8
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    assert np.isinf(f.depth[0]).all()  # the top row is sky: nothing there
    assert set(np.unique(f.labels)) <= set(range(13)) and (f.labels > 0).any()


def test_visible_keypoints_project_into_their_own_mask(frames):
    n_visible = 0
    for name, scene, T, f, uv, vis in frames:
        inst = scene.car.category.keypoint_instance_ids()
        for k in np.flatnonzero(vis):
            u, v = (int(round(c)) for c in uv[k])
            patch = f.labels[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]  # a pixel of tolerance at edges
            assert (patch == inst[k]).any(), (name, T, scene.car.category.keypoint_names[k])
            n_visible += 1
    assert n_visible > 0.35 * 14 * len(frames)  # most views see a good share of the keypoints


def test_hidden_side_keypoints_are_not_visible(frames):
    # from straight behind-left at eye height, the right wheels hide behind the car
    name, scene, T, f, uv, vis = frames[1]  # template, view (0, -5.5): the car's left side
    names = scene.car.category.keypoint_names
    seen = {names[k] for k in np.flatnonzero(vis)}
    assert {"wheel_lf", "wheel_lb"} <= seen
    assert not {"wheel_rf", "wheel_rb", "mirror_r"} & seen


def test_depth_matches_keypoint_depth(frames):
    for name, scene, T, f, uv, vis in frames:
        z = keypoints_in_camera(scene, T)[:, 2]
        tol = np.array([scene.car.keypoint_tolerance_m[n] for n in scene.car.category.keypoint_names])
        for k in np.flatnonzero(vis):
            u, v = (int(round(c)) for c in uv[k])
            if f.labels[v, u] == scene.car.category.keypoint_instance_ids()[k]:
                assert z[k] - tol[k] - 0.01 <= f.depth[v, u] <= z[k] + 0.03, (name, k)


def test_ground_depth_backprojects_onto_the_ground(frames):
    for name, scene, T, f, uv, vis in frames[:8]:
        v, u = np.nonzero((f.labels == 0) & np.isfinite(f.depth))
        pick = np.linspace(0, len(u) - 1, 200).astype(int)
        p_cam = CAM.backproject(np.c_[u[pick], v[pick]], f.depth[v[pick], u[pick]])
        down = T.apply(p_cam)[:, 2]
        assert np.abs(down).max() < 0.02 + 0.002 * np.abs(p_cam[:, 2]).max(), name


def test_labels_agree_with_rgb(frames):
    for name, scene, T, f, uv, vis in frames:
        spec = scene.car.spec
        wheel = (f.labels >= 3) & (f.labels <= 6)
        if wheel.sum() > 200:
            lum = f.rgb[wheel].mean(axis=1)
            assert np.median(lum) < 60, name  # mostly dark tyre
        if max(spec.body_rgb) - min(spec.body_rgb) < 0.3:
            continue  # a grey or white body in shade is the ground's colour: nothing to tell apart
        body = f.rgb[f.labels == 1].astype(float)
        ground = f.rgb[f.labels == 0].astype(float)
        body_colour = np.median(body, axis=0)
        assert np.argmax(body_colour) == np.argmax(spec.body_rgb), name  # the body's hue
        close = np.linalg.norm(ground - body_colour, axis=1) < 25
        assert close.mean() < 0.01, name  # no car colour among background pixels


@pytest.mark.parametrize("camera", [CAM, ODD_CAM], ids=["centred", "fx!=fy,off-centre"])
def test_intrinsics_match_mujoco(camera):
    """Rays through PinholeCamera pixel centres hit what MuJoCo rendered at those pixels."""
    scene = build_scene(build_car(load_car("template")), (0.0, 0.0, 0.0), WorldConfig(), camera)
    with SceneRenderer(scene) as r:
        data = scene.make_data()
        for view in VIEWS[:3]:
            T = look_at(*view, yaw_offset_rad=0.15)  # the car off the image centre
            f = r.render(data, T, what=("labels", "depth"))
            v, u = np.nonzero(f.labels > 0)
            v0, v1 = max(v.min() - 3, 0), min(v.max() + 3, camera.height_px - 1)
            u0, u1 = max(u.min() - 3, 0), min(u.max() + 3, camera.width_px - 1)
            V, U = np.mgrid[v0:v1 + 1, u0:u1 + 1]
            labels, depth = raycast_pixels(scene, T, np.c_[U.ravel(), V.ravel()], data=data)
            rendered = f.labels[v0:v1 + 1, u0:u1 + 1].ravel()
            assert (labels == rendered).mean() > 0.998  # a 0.5 px shift would break every edge
            for inst in np.unique(rendered[rendered > 0]):
                a = np.argwhere(labels.reshape(U.shape) == inst).mean(0)
                b = np.argwhere(rendered.reshape(U.shape) == inst).mean(0)
                assert np.abs(a - b).max() < 0.15  # a convention error would be 0.5 px
            # boxes only: MuJoCo draws cylinders (wheels) as prisms, rays hit the true cylinder
            same = (labels == rendered) & (labels > 0) & ((labels < 3) | (labels > 6))
            d_rendered = f.depth[v0:v1 + 1, u0:u1 + 1].ravel()
            assert np.all(np.abs(depth[same] - d_rendered[same]) < 0.002 + 0.002 * depth[same])


def test_ray_visibility_agrees_with_depth_visibility(frames):
    agree = total = 0
    for name, scene, T, f, uv, vis in frames:
        _, vis_rays = project_keypoints(scene, T)
        agree += int((vis_rays == vis).sum())
        total += len(vis)
    assert agree >= 0.97 * total


def test_render_subset_and_bad_request(rig):
    scene, renderer, data = rig["template"]
    f = renderer.render(data, look_at(*VIEWS[0]), what=("depth",))
    assert f.rgb is None and f.labels is None and f.depth is not None
    with pytest.raises(ValueError, match="unknown outputs"):
        renderer.render(data, look_at(*VIEWS[0]), what=("normals",))
    with pytest.raises(ValueError, match="camera differs"):
        SceneRenderer(scene, ODD_CAM)


def test_a_dropped_renderer_does_not_break_the_next(rig):
    import gc

    scene, renderer, data = rig["template"]
    T = look_at(*VIEWS[0])
    reference = renderer.render(data, T)
    first = SceneRenderer(scene)
    second = SceneRenderer(scene)
    del first
    gc.collect()  # the first one's GL objects are freed now, while the second one's context lives
    again = second.render(data, T)
    assert np.array_equal(again.labels, reference.labels) and np.array_equal(again.rgb, reference.rgb)
    second.close()
    with pytest.raises(RuntimeError, match="after close"):
        second.render(data, T)
    # renderers of different scenes share the thread's GL context: interleaving them is safe
    van_scene, van_renderer, van_data = rig["van_a"]
    van = van_renderer.render(van_data, T)
    assert np.array_equal(renderer.render(data, T).labels, reference.labels)
    assert np.array_equal(van_renderer.render(van_data, T).rgb, van.rgb)


def test_scene_labels_collision_and_extra_body():
    drone = ('<body name="drone" pos="0 -6 1.5"><freejoint/>'
             '<geom name="drone_hull" type="sphere" size="0.3" group="3" mass="1.5"/></body>')
    scene = build_scene(build_car(load_car("sedan")), (1.0, 2.0, 0.7), WorldConfig(), CAM,
                        extra_worldbody_xml=drone)
    m = scene.model
    cat = scene.car.category
    for gid in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gid)
        if name.startswith("car/"):
            assert m.geom_contype[gid] and m.geom_conaffinity[gid]
            part = next(p for p in scene.car.parts if "car/" + p.name == name)
            assert scene.instance_of_geom[gid] == cat.instance_id(part.instance)
        else:
            assert scene.instance_of_geom[gid] == 0
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    assert m.geom_type[ground] == mujoco.mjtGeom.mjGEOM_PLANE
    assert scene.T_world_car.t == pytest.approx([1.0, 2.0, 0.0]) and scene.T_world_car.yaw == pytest.approx(0.7)
    # the car's yaw is applied: its headlights are ahead along the yaw direction
    kp = scene.T_world_car.apply(scene.car.keypoints_car_m["headlight_l"])
    assert np.dot(kp[:2] - [1.0, 2.0], [np.cos(0.7), np.sin(0.7)]) > 2.0


def test_clutter_keeps_out_of_the_car_and_is_seeded():
    car = build_car(load_car("template"))
    a = build_scene(car, (0, 0, 0), WorldConfig(), CAM, rng=np.random.default_rng(5), clutter=True)
    b = build_scene(car, (0, 0, 0), WorldConfig(), CAM, rng=np.random.default_rng(5), clutter=True)
    assert a.xml == b.xml
    m = a.model
    d = a.make_data()
    ids = [g for g in range(m.ngeom) if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g).startswith("clutter")]
    assert len(ids) >= 6
    for g in ids:
        p_ned = np.array([d.geom_xpos[g][1], d.geom_xpos[g][0], 0.0])
        assert car.distance_to_hull_m(p_ned) - np.hypot(*m.geom_size[g][:2]) > 4.0
    with pytest.raises(ValueError, match="needs an rng"):
        build_scene(car, (0, 0, 0), WorldConfig(), CAM, clutter=True)


def test_lighting_changes_the_image_not_the_labels(rig):
    scene = rig["template"][0]
    T = look_at(*VIEWS[2])
    images = []
    lights = (Lighting(azimuth_deg=0, elevation_deg=80, diffuse=0.8, ambient=0.25),
              Lighting(azimuth_deg=200, elevation_deg=20, diffuse=0.3, ambient=0.5))
    for light in lights:
        s = build_scene(scene.car, (0, 0, 0), WorldConfig(), CAM, rng=np.random.default_rng(2), lighting=light)
        with SceneRenderer(s) as r:
            images.append(r.render(s.make_data(), T, what=("rgb", "labels")))
    car = images[0].labels > 0
    assert np.abs(images[0].rgb[car].astype(int) - images[1].rgb[car]).mean() > 10
    assert np.array_equal(images[0].labels, images[1].labels)
    a, b = random_lighting(np.random.default_rng(1)), random_lighting(np.random.default_rng(1))
    assert a == b and a != random_lighting(np.random.default_rng(2))


def test_a_shadow_casting_sun_darkens_the_ground_beside_the_car_only(rig):
    """``world.light_shadows`` (the lowsun condition): the car's shadow falls on the ground away from
    the sun; labels and the car's own lit faces stay as they are."""
    scene = rig["template"][0]
    T = look_at(*VIEWS[0])
    images = []
    for shadows in (False, True):
        cfg = WorldConfig(light_azimuth_deg=90.0, light_elevation_deg=15.0, light_shadows=shadows)
        s = build_scene(scene.car, (0, 0, 0), cfg, CAM, rng=np.random.default_rng(2))
        with SceneRenderer(s) as r:
            images.append(r.render(s.make_data(), T, what=("rgb", "labels")))
    ground = images[0].labels == 0
    darker = (images[0].rgb.astype(int).sum(axis=2) - images[1].rgb.astype(int).sum(axis=2)) > 30
    assert np.array_equal(images[0].labels, images[1].labels)
    assert (darker & ground).sum() > 2000  # a long shadow on the ground
    west = darker & ground
    cols = np.nonzero(west.any(axis=0))[0]
    car_cols = np.nonzero((~ground).any(axis=0))[0]
    assert np.median(cols) < np.median(car_cols)  # sun from the east (seen from the south): shadow to the west


def test_snapshot_writes_png_and_rejects_bad_poses(tmp_path):
    cfg = SimConfig()
    plain = write_snapshot("sedan", (-6.0, 0.0, -1.5, 0.0), tmp_path / "a.png", sim_cfg=cfg)
    over = write_snapshot("sedan", (-6.0, 0.0, -1.5, 0.0), tmp_path / "b.png", overlay=True, sim_cfg=cfg)
    img_a, img_b = cv2.imread(str(plain)), cv2.imread(str(over))
    assert img_a.shape == (cfg.camera.height_px, cfg.camera.width_px, 3)
    assert np.abs(img_a.astype(int) - img_b).mean() > 0.5
    with pytest.raises(ValueError, match="inside the car"):
        write_snapshot("sedan", (0.5, 0.0, -0.6, 0.0), tmp_path / "c.png", sim_cfg=cfg)
    with pytest.raises(ValueError, match="below the ground"):
        write_snapshot("sedan", (-6.0, 0.0, 0.2, 0.0), tmp_path / "d.png", sim_cfg=cfg)


_RENDER_HASH = """
import hashlib, sys
from config import load_sim_config
from sitl.physics.world import SimWorld
w = SimWorld(load_sim_config(), "sedan", start=(8.0, 0.5, 3.0), seed=1)
h = hashlib.sha256()
for _ in range(6):
    for _ in range(40):
        w.step()
    h.update(w.render(("rgb",)).rgb.tobytes())
print(h.hexdigest())
"""


def test_llvmpipe_renders_the_same_pixels_on_one_thread():
    """`mavinspect eval` workers render with LP_NUM_THREADS=1 (app/evaluation/eval.py): the figures must not
    depend on it, so the pixels must not (a software GL renderer other than llvmpipe ignores the variable)."""
    import subprocess
    import sys

    def digest(env_extra):
        env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        env.update(MUJOCO_GL="egl", **env_extra)
        out = subprocess.run([sys.executable, "-c", _RENDER_HASH], env=env, capture_output=True, text=True,
                             timeout=120, check=True)
        return out.stdout.strip().splitlines()[-1]

    assert digest({"LP_NUM_THREADS": "1"}) == digest({})
