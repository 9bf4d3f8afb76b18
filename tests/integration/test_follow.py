"""Camera-follow (sitl/follow/follow.py, its pose sitl/follow/follow_pose.py) against a pymavlink "fake PX4".

The fake sends what PX4 SITL sends a ground station (HEARTBEAT, LOCAL_POSITION_NED,
ATTITUDE_QUATERNION or ATTITUDE) at 50 Hz; the test checks the follower finds it,
serves frames rendered from the reported pose and stamped with its boot time,
and turns a pose inside the car into one collision event.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.video.video_mjpeg import MjpegVideoSource
from config import CameraConfig, VideoConfig
from control.geometry import Pose, R_to_quat, euler_to_R
from sitl.follow.follow import open_mavlink, run_follow
from sitl.follow.follow_pose import PoseTracker

CAMERA = CameraConfig(width_px=160, height_px=120, fx_px=100.0, fy_px=100.0, cx_px=80.0, cy_px=60.0,
                      rate_hz=20.0, tilt_deg=10.0)
CAR_AT = (8.0, 2.0, 30.0)  # north_m, east_m, yaw_deg in the autopilot's local frame
START_NED = (0.0, 2.0, -1.5)
START_YAW_RAD = 0.0  # looking north, at the car


ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 SIH's home (lat_deg, lon_deg, alt_m)


def local_to_global(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    from sitl.follow.follow_pose import EARTH_RADIUS_M

    lat = ORIGIN[0] + math.degrees(north_m / EARTH_RADIUS_M)
    lon = ORIGIN[1] + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN[0]))))
    return lat, lon, ORIGIN[2] - down_m


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakePx4:
    """Streams the pose in ``self.pose`` ((n, e, d), yaw_rad) like PX4's GCS link, from a thread."""

    def __init__(self, port: int, use_quaternion: bool = True):
        self.mav = open_mavlink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.pose = (START_NED, START_YAW_RAD)
        self.truth_pose = None  # ((n, e, d), yaw_rad): also send it as PX4 SIH does (HIL_STATE_QUATERNION)
        self.use_quaternion = use_quaternion
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self.heard: list[str] = []
        self.thread = threading.Thread(target=self._run, daemon=True)

    def boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000)

    def _run(self):
        mav, n = self.mav.mav, 0
        while not self.stop.is_set():
            if n % 50 == 0:
                mav.heartbeat_send(2, 12, 129, 6 << 16, 4)  # QUADROTOR, PX4, armed+custom, OFFBOARD
            (north, east, down), yaw = self.pose
            ms = self.boot_ms()
            mav.local_position_ned_send(ms, north, east, down, 0.0, 0.0, 0.0)
            if self.use_quaternion:
                mav.attitude_quaternion_send(ms, *R_to_quat(euler_to_R(0.0, 0.0, yaw)), 0.0, 0.0, 0.0)
            else:
                mav.attitude_send(ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
            if self.truth_pose is not None:
                (tn, te, td), tyaw = self.truth_pose
                lat, lon, alt = local_to_global(tn, te, td)
                mav.hil_state_quaternion_send(0, R_to_quat(euler_to_R(0.0, 0.0, tyaw)), 0.0, 0.0, 0.0,
                                              round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
                                              0, 0, 0, 0, 0, 0, 0, 0)  # PX4 sends time_usec 0
                if n % 25 == 0:
                    mav.gps_global_origin_send(round(ORIGIN[0] * 1e7), round(ORIGIN[1] * 1e7),
                                               round(ORIGIN[2] * 1e3), 0)
            while (msg := self.mav.recv_match(blocking=False)) is not None:
                self.heard.append(msg.get_type())
            n += 1
            self.stop.wait(0.02)


@pytest.fixture
def follow_run(request, tmp_path):
    """Start run_follow (truth stream and frames log on) on a thread with a FakePx4 feeding it; yields
    (box with the follower, fake, events)."""
    use_quaternion = getattr(request, "param", True)
    port = free_udp_port()
    ready, stop, events = threading.Event(), threading.Event(), []
    box = SimpleNamespace(follower=None, result=None, error=None)

    def on_ready(f):
        box.follower = f
        ready.set()

    def target():
        try:
            box.result = run_follow(f"udpin:127.0.0.1:{port}", "sedan", CAR_AT, VideoConfig(port=0), CAMERA,
                                    stop, on_event=events.append, on_ready=on_ready, truth_port=0,
                                    frames_log=tmp_path / "frames.jsonl")
        except BaseException as exc:  # surfaced in the test thread
            box.error = exc
            ready.set()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    assert ready.wait(20) and box.error is None, box.error
    fake = FakePx4(port, use_quaternion)
    fake.thread.start()
    yield box, fake, events
    fake.stop.set()
    fake.thread.join(5)
    stop.set()
    th.join(20)
    assert not th.is_alive() and box.error is None, box.error


def read_frames(url: str, n: int, timeout_s: float = 20.0):
    async def go():
        out = []
        async with MjpegVideoSource(url) as src:
            async for f in src:
                out.append(f)
                if len(out) >= n:
                    return out
    return asyncio.run(asyncio.wait_for(go(), timeout_s))


def expected_render(follower, position_ned, yaw_rad) -> np.ndarray:
    """What the camera should see from that pose, rendered here on a second GL context."""
    from sitl.follow.follow_pose import ReportedPose
    from sitl.render.render import SceneRenderer

    pose = ReportedPose(0.0, Pose(euler_to_R(0.0, 0.0, yaw_rad), position_ned), 0.0)
    with SceneRenderer(follower.scene, follower.camera) as r:
        return r.render(follower.scene.make_data(), follower.T_world_cam(pose), what=("rgb",)).rgb


@pytest.mark.parametrize("follow_run", [True, False], ids=["attitude-quaternion", "attitude-euler"],
                         indirect=True)
def test_follow_serves_frames_rendered_from_reported_pose(follow_run):
    box, fake, _ = follow_run
    frames = read_frames(box.follower.video_url, 8)
    stamps = [f.stamp_s for f in frames]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])) and 0.0 <= stamps[0] <= fake.boot_ms() / 1000
    want = expected_render(box.follower, START_NED, START_YAW_RAD).astype(float)
    away = expected_render(box.follower, START_NED, math.pi).astype(float)
    got = frames[-1].image.astype(float)
    assert np.abs(got - want).mean() < 6.0  # JPEG's error only
    differ = np.abs(want - away).max(axis=-1) > 30  # where the two poses show other things (the car)
    assert differ.mean() > 0.02
    assert np.abs(got - away)[differ].mean() > 4 * np.abs(got - want)[differ].mean()
    assert "HEARTBEAT" in fake.heard and "COMMAND_LONG" in fake.heard  # a GCS heartbeat, stream requests


def test_follow_pose_inside_car_raises_one_collision_event(follow_run):
    box, fake, events = follow_run
    read_frames(box.follower.video_url, 2)  # the follower has the pose
    assert events == [] and box.follower.min_clearance_m > 3.0
    car_centre = box.follower.scene.T_world_car.apply([0.0, 0.0, -0.8])
    fake.pose = (tuple(car_centre), START_YAW_RAD)
    deadline = time.monotonic() + 10
    while not events and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # more messages from inside: still one event
    assert len(events) == 1
    ev = events[0]
    assert ev.kind == "collision" and np.allclose(ev.detail["position_m"], car_centre, atol=1e-3)
    assert ev.detail["penetration_m"] > 0.3
    fake.pose = (START_NED, START_YAW_RAD)  # out, then in again: a second event
    time.sleep(0.3)
    fake.pose = (tuple(car_centre), START_YAW_RAD)
    deadline = time.monotonic() + 10
    while len(events) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(events) == 2 and box.follower.min_clearance_m < 0


def test_follow_serves_the_truth_of_its_frames_and_logs_them(follow_run, tmp_path):
    """`sim follow --truth`: per published frame the labels, keypoints and the camera pose it was rendered
    from, under the video's frame index (what `fly --truth URL --perception oracle` flies and scores by);
    `--frames-log`: one line per frame with the pose it shows."""
    import json

    from app.sim.oracle_truth import StreamTruth
    from sitl.follow.follow_pose import ReportedPose

    box, fake, _ = follow_run
    frames = read_frames(box.follower.video_url, 3)
    with StreamTruth(box.follower.truth_url, wait_s=2.0) as truth:
        frames = read_frames(box.follower.video_url, 3)
        index = frames[-1].index
        gt = truth.truth(index, frames[-1].stamp_s)
        assert gt is not None
        T = truth.T_world_cam(index)
    want = box.follower.T_world_cam(ReportedPose(0.0, Pose(euler_to_R(0.0, 0.0, START_YAW_RAD), START_NED), 0.0))
    assert np.allclose(T, want.as_matrix(), atol=1e-6)
    assert gt.instance_labels.shape == (CAMERA.height_px, CAMERA.width_px)
    assert (gt.instance_labels > 0).mean() > 0.01  # the car, seen from the start
    assert np.count_nonzero(gt.keypoint_visible) >= 3
    logged, deadline = None, time.monotonic() + 5.0  # the line follows its frame: written just after publishing
    while logged is None and time.monotonic() < deadline:
        lines = [json.loads(line) for line in (tmp_path / "frames.jsonl").read_text().splitlines()]
        logged = next((d for d in lines if d["index"] == index), None)
        time.sleep(0.02)
    assert logged is not None, f"frame {index} never logged"
    assert np.allclose(logged["body_ned"], START_NED, atol=1e-3) and logged["stamp_s"] == frames[-1].stamp_s
    assert logged["published_s"] >= logged["pose_received_s"]


def test_follow_renders_the_simulators_true_pose_when_the_autopilot_sends_it(follow_run):
    """PX4 SIH's estimate is 0.1-0.5 m off its true pose; the built-in simulator renders the camera at the
    true pose while the app flies on odometry, and so does follow when the autopilot sends its ground
    truth (HIL_STATE_QUATERNION in the local frame of GPS_GLOBAL_ORIGIN)."""
    box, fake, _ = follow_run
    truth_ned = (START_NED[0] + 0.8, START_NED[1] - 0.5, START_NED[2] - 0.3)
    fake.truth_pose = (truth_ned, START_YAW_RAD + 0.3)
    deadline = time.monotonic() + 10
    while not box.follower.tracker.has_truth and time.monotonic() < deadline:
        time.sleep(0.05)
    frames = read_frames(box.follower.video_url, 4)
    want = expected_render(box.follower, truth_ned, START_YAW_RAD + 0.3).astype(float)
    estimate = expected_render(box.follower, START_NED, START_YAW_RAD).astype(float)
    got = frames[-1].image.astype(float)
    differ = np.abs(want - estimate).max(axis=-1) > 30
    assert differ.mean() > 0.02
    assert np.abs(got - estimate)[differ].mean() > 4 * np.abs(got - want)[differ].mean()
    assert np.allclose(box.follower.tracker.truth_position_m, truth_ned, atol=0.02)  # 1e-7 deg: ~1 cm


def test_pose_tracker_prefers_the_truth_while_it_keeps_up():
    from sitl.follow.follow_pose import TRUTH_STALE_MESSAGES

    t = PoseTracker()
    msg = lambda kind, **kw: SimpleNamespace(get_type=lambda: kind, **kw)  # noqa: E731
    t.update(msg("LOCAL_POSITION_NED", time_boot_ms=1000, x=1.0, y=2.0, z=-3.0))
    lat, lon, alt = local_to_global(1.5, 2.5, -3.5)
    hil = msg("HIL_STATE_QUATERNION", lat=round(lat * 1e7), lon=round(lon * 1e7), alt=round(alt * 1e3),
              attitude_quaternion=[1.0, 0.0, 0.0, 0.0])
    t.update(hil)
    assert t.pose(0.0).source == "estimate"  # no origin yet: the truth cannot be placed
    t.update(msg("GPS_GLOBAL_ORIGIN", latitude=round(ORIGIN[0] * 1e7), longitude=round(ORIGIN[1] * 1e7),
                 altitude=round(ORIGIN[2] * 1e3)))
    p = t.pose(0.0)
    assert p.source == "truth" and np.allclose(p.T_world_body.t, [1.5, 2.5, -3.5], atol=0.02)
    assert np.allclose(p.T_estimate.t, [1, 2, -3]) and p.time_s == 1.0  # stamped by the estimate's clock
    for i in range(TRUTH_STALE_MESSAGES + 1):  # the truth stopped: back to the estimate
        t.update(msg("ATTITUDE", time_boot_ms=1000 + i, roll=0.0, pitch=0.0, yaw=0.0))
    assert t.pose(0.0).source == "estimate"


def test_pose_tracker_folds_messages():
    t = PoseTracker()
    msg = lambda kind, **kw: SimpleNamespace(get_type=lambda: kind, **kw)  # noqa: E731
    assert t.pose(0.0) is None
    assert not t.update(msg("ATTITUDE", time_boot_ms=1000, roll=0.0, pitch=0.0, yaw=0.5))
    assert t.update(msg("LOCAL_POSITION_NED", time_boot_ms=1200, x=1.0, y=2.0, z=-3.0))
    assert not t.update(msg("SYS_STATUS"))
    p = t.pose(5.0)
    assert p.time_s == 1.2 and np.allclose(p.T_world_body.t, [1, 2, -3])
    assert math.isclose(p.T_world_body.yaw, 0.5) and t.messages == 2


def test_follow_renders_the_scene_the_simulator_renders_for_the_same_seed():
    """`sim follow --seed S` and `sim serve --seed S` put the car on the same ground (issue 16: follow
    rendered a grey checker where the built-in simulator's ground is coloured by its seed)."""
    from config import load_sim_config
    from sitl.follow.follow import CameraFollower
    from sitl.physics.world import SimWorld

    sim_cfg = load_sim_config()

    def ground(xml: str) -> str:
        return next(line for line in xml.splitlines() if "ground_tex" in line)

    for seed in (0, 7):
        world = SimWorld(sim_cfg, "sedan", start=(-8.0, 0.0, 0.0), seed=seed, render=False)
        follower = CameraFollower(f"udpin:127.0.0.1:{free_udp_port()}", "sedan", (8.0, 0.0, 0.0),
                                  VideoConfig(port=0), sim_cfg.camera, sim_cfg.world, seed=seed)
        try:
            assert ground(follower.scene.xml) == ground(world.scene.xml)
        finally:
            follower.close()
    a, b = (SimWorld(sim_cfg, "sedan", start=(-8.0, 0.0, 0.0), seed=s, render=False) for s in (0, 7))
    assert ground(a.scene.xml) != ground(b.scene.xml)  # the seed matters


def test_follow_frames_show_the_newest_pose_when_rendering_is_slower_than_the_camera(follow_run, monkeypatch):
    """A frame that takes longer than the camera period (a busy machine) must not stop the MAVLink reading
    (issue 16: follow read the socket only between frames, PX4's stream piled up, and its frames showed
    poses 15-40 s old): every frame shows a pose at most a few messages old, stamped with its time."""
    from sitl.follow.follow import CameraFollower

    box, fake, _ = follow_run
    publish = CameraFollower._publish

    def slow_publish(self, renderer, data, pose):
        time.sleep(2.0 / CAMERA.rate_hz)  # twice the camera period: the loop never waits for its next frame
        publish(self, renderer, data, pose)

    monkeypatch.setattr(CameraFollower, "_publish", slow_publish)
    read_frames(box.follower.video_url, 3)
    for _ in range(3):
        frames = read_frames(box.follower.video_url, 4)
        behind_s = fake.boot_ms() / 1000 - frames[-1].stamp_s
        assert 0.0 <= behind_s < 0.5, behind_s  # the frame's render time (~0.1 s) + a message period
        time.sleep(0.5)
