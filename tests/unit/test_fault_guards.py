"""What the fault matrix found unsafe, each held here (issue 15; docs/faults.md): a link down, no new
frame, a jumped odometry, an impossible perception result, a frozen stream."""

import dataclasses

import numpy as np

from app.drivers.frame_guard import RepeatedFrames
from app.drivers.mission_tick import implausible
from control.types import VelocityBodyFrd
from mission_bench import Bench, FakeInduction
from perception.types import Detections


def toward_car(b, cmd) -> float:
    """The command's horizontal speed toward the bench car's centre."""
    to_car = (FakeInduction().T_world_template.t - b.pose.position_m)[:2]
    return float(cmd.to_ned(b.pose.yaw_rad)[:2] @ to_car / np.linalg.norm(to_car))


def approaching(b):
    b.run_to_state("PART_IBVS")
    for _ in range(3):
        out = b.tick()
    assert toward_car(b, out.command) > 0.005  # the part approach closes on the car (the bench servo is slow)
    return out


def test_while_the_link_is_down_the_mission_hovers_until_it_aborts():
    b = Bench()
    approaching(b)
    b.vehicle = dataclasses.replace(b.vehicle, link_ok=False)
    out = b.tick()
    assert out.state == "PART_IBVS" and out.command == VelocityBodyFrd.zero()
    assert b.events("guard")[-1].data["reason"] == "link down"
    b.vehicle = dataclasses.replace(b.vehicle, link_ok=True)
    b.tick()
    assert b.events("guard")[-1].data["reason"] == "cleared" and not b.events("abort")


def test_without_a_new_frame_no_command_points_toward_the_car():
    b = Bench()
    approaching(b)
    b.detections_on = False
    outs = [b.tick() for _ in range(int(1.2 / b.dt_s))]  # past frame_gap_s, before PERCEPTION_LOST
    late = [o for o in outs if o.time_s - outs[0].time_s > b.cfg.abort.frame_gap_s + b.dt_s]
    assert late and all(o.command is None or toward_car(b, o.command) <= 1e-9 for o in late)
    assert b.events("guard")[-1].data["reason"] == "no new frame"


def test_an_odometry_jump_aborts():
    b = Bench()
    approaching(b)
    b.pose = dataclasses.replace(b.pose, north_m=b.pose.north_m + 5.0)
    out = b.tick()
    assert out.state == "ABORT" and "odometry jumped 5.0 m" in b.events("abort")[-1].data["reason"]


def _det(uv, conf=None):
    k = len(uv)
    return Detections(1, 0.0, (320, 240), np.zeros((240, 320), np.uint8), np.asarray(uv, float),
                      np.ones(k) if conf is None else np.asarray(conf, float))


def test_impossible_keypoints_are_withheld_whole():
    assert implausible(_det([[10.0, 20.0], [300.0, 200.0]])) is None
    assert implausible(_det([[np.nan, 20.0], [300.0, 200.0]])) == "keypoints not finite"
    assert "outside" in implausible(_det([[-1600.0, 1680.0], [300.0, 200.0]]))
    assert implausible(_det([[-1600.0, 1680.0], [300.0, 200.0]], conf=[0.0, 1.0])) is None  # not detected
    assert implausible(_det([[np.nan, np.nan], [300.0, 200.0]], conf=[0.0, 1.0])) is None  # the oracle's unseen


def test_a_repeated_frame_is_seen_as_frozen():
    events = []
    g = RepeatedFrames(events.append)
    a, b = np.zeros((4, 4, 3), np.uint8), np.ones((4, 4, 3), np.uint8)
    assert [g.repeat(x, t) for t, x in enumerate([a, b, b.copy(), b, a])] == [False, False, True, True, False]
    assert [e["kind"] for e in events] == ["video_frozen", "video_unfrozen"] and events[1]["repeated_frames"] == 2


def test_when_the_newest_result_sees_no_car_no_command_points_toward_it():
    b = Bench()
    approaching(b)
    b.labels = lambda: np.zeros((b.mission.camera.height_px, b.mission.camera.width_px), np.uint8)
    out = b.tick()
    assert b.events("guard")[-1].data["reason"] == "no car in view"
    assert out.command is None or toward_car(b, out.command) <= 1e-9
