"""app/sim/sim_truth.py FollowTruth: the truth of a flight through a real autopilot's SITL and `sim follow --truth`."""

from __future__ import annotations

import math

import numpy as np

from app.sim.sim_truth import FollowTruth
from config import CameraConfig
from control.geometry import PinholeCamera, Pose, T_world_cam, rot_z


class _Stream:
    def __init__(self, poses):
        self.poses = poses  # frame index -> 4x4 T_world_cam

    def received(self):
        return [(i, 0.0) for i in sorted(self.poses)]

    def T_world_cam(self, index):
        return self.poses.get(index)


def test_follow_truth_pose_is_the_rendered_body_pose_in_the_autopilots_frame():
    """The follower renders from the autopilot's local NED pose, the frame the app's odometry is in:
    the truth pose of a frame is the body pose it was rendered from, with no origin shift."""
    cfg = CameraConfig(tilt_deg=20.0, mount="stabilised", position_body_m=(0.12, 0.0, 0.03))
    bodies = {5: (np.array([1.0, -2.0, -2.5]), 0.7), 9: (np.array([3.0, 1.0, -1.5]), -2.0)}
    poses = {i: T_world_cam(Pose(rot_z(yaw), p), math.radians(cfg.tilt_deg), cfg.position_body_m).as_matrix()
             for i, (p, yaw) in bodies.items()}
    truth = FollowTruth(_Stream(poses), cfg, PinholeCamera.from_config(cfg), category=None)
    for i, (p, yaw) in bodies.items():
        pose, clearance = truth.pose_and_clearance(i)
        assert np.allclose(pose.position_m, p, atol=1e-9) and math.isclose(pose.yaw_rad, yaw, abs_tol=1e-9)
        assert clearance is None  # the follower's own log has the clearance and collisions
    newest, _ = truth.pose_and_clearance(None)
    assert np.allclose(newest.position_m, bodies[9][0])
    assert truth.pose_and_clearance(7) == (None, None) and truth.pop_events() == []
    assert not truth.counts_collisions  # no events file: the run says it did not count them (null)


def test_follow_truth_counts_the_followers_collisions_from_now_on(tmp_path):
    """`sim follow --events` appends its collision events; a flight's FollowTruth takes only those after it
    started (a follower serves several flights), so summary.json counts that flight's collisions."""
    from sitl.follow.follow import event_line
    from sitl.types import SimEvent

    events = tmp_path / "follow_events.jsonl"
    events.write_text(event_line(SimEvent(3.0, "collision", {"source": "follow"})))
    cfg = CameraConfig()
    truth = FollowTruth(_Stream({}), cfg, PinholeCamera.from_config(cfg), None, events)
    assert truth.counts_collisions and truth.pop_events() == []
    with open(events, "a") as fh:
        fh.write(event_line(SimEvent(40.5, "collision", {"penetration_m": 0.01, "source": "follow"})))
    got = truth.pop_events()
    assert [e["time_s"] for e in got] == [40.5] and got[0]["kind"] == "collision"
    assert truth.pop_events() == []


def test_follow_pairing_report_separates_the_apps_pairing_from_the_autopilots_error():
    """sitl/follow/follow_pairing.py: per tick, pose_at_capture against the pose the frame was rendered from
    (the truth) and against the autopilot's estimate then (the app's own pairing)."""
    from sitl.follow.follow_pairing import pairing_report

    frames = [{"index": i, "source": "truth", "body_ned": [float(i), 0.0, -2.0], "yaw_rad": 0.1,
               "estimate_ned": [float(i) + 0.3, 0.0, -2.0], "estimate_yaw_rad": 0.0,
               "pose_received_s": 10.0 + i, "published_s": 10.05 + i} for i in range(5)]
    ticks = [{"frame_index": i, "pose_at_capture": [float(i) + 0.3, 0.0, -2.0, 0.0]} for i in range(5)]
    ticks.append({"frame_index": None, "pose_at_capture": None})
    r = pairing_report(frames, ticks)
    assert r["estimate"]["ticks"] == 5 and r["estimate"]["position_m"]["max"] == 0.0
    assert r["rendered"]["position_m"]["p50"] == 0.3 and abs(r["rendered"]["yaw_deg"]["p50"] - 5.73) < 0.01
    assert abs(r["pose_age_at_publish_ms"]["p50"] - 50.0) < 0.1 and r["sources"] == ["truth"]
