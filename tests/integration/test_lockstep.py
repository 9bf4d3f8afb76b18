"""The lockstep runner and `mavinspect eval` on one side of one unseen car, and random start poses.

One short evaluation (suv_a, front side: its two headlights; 160x120 camera at 10 Hz) is
flown once for the module; the tests read its run folder and the evaluation summary.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.evaluation.eval import format_table, run_eval
from app.drivers.setpoints import LockstepSetpoints
from app.report.runlog import read_jsonl, read_run
from app.sim.start_pose import _car_model, car_in_view, draw_start
from config import load_sim_config
from control.types import VelocityBodyFrd

pytestmark = pytest.mark.slow

TICK_KEYS = {"t_s", "state", "part", "pose_ned", "truth_ned", "cmd", "cmd_raw", "feature_error", "servo",
             "clearance_m", "safety", "range_height_m"}


# --- start poses ---------------------------------------------------------------------------


@pytest.mark.parametrize("car", ["compact", "van_b", "pickup_a"])
def test_start_poses_are_on_the_ground_facing_the_car_in_view_and_never_inside(car):
    cam = load_sim_config().camera
    model = _car_model(car)
    for seed in range(8):
        n, e, yaw = draw_start(model, seed, cam)
        assert 5.0 <= np.hypot(n, e) <= 9.0
        assert model.distance_to_hull_m(np.array([n, e, 0.0])) >= 2.0
        to_car = np.arctan2(-e, -n)
        assert abs(np.angle(np.exp(1j * (yaw - to_car)))) <= np.radians(3.0) + 1e-9
        assert car_in_view(model, (n, e, yaw), cam, altitude_m=2.5)
        assert draw_start(model, seed, cam) == (n, e, yaw)  # deterministic per seed
    assert not car_in_view(model, (7.0, 0.0, 0.0), cam, altitude_m=2.5)  # facing away


def test_a_start_that_cannot_see_the_car_is_refused():
    cam = load_sim_config().camera
    with pytest.raises(ValueError, match="keeps it in view"):
        draw_start("van_b", 0, cam, min_range_m=2.6, max_range_m=2.7, min_clearance_m=0.0)
    with pytest.raises(ValueError, match="min_range_m"):
        draw_start("van_b", 0, cam, min_range_m=9.0, max_range_m=5.0)


# --- pieces of the loop --------------------------------------------------------------------


def test_the_lockstep_stream_sends_at_its_rate_on_simulated_time_and_the_watchdog_hovers():
    """The real-time stream's policy (app/drivers/setpoints.py) on simulated time: 25 Hz whatever the control
    rate, the newest command, zero velocity once it is 0.3 s old, and the same events."""
    sent, events = [], []
    s = LockstepSetpoints(lambda now_s, cmd: sent.append((now_s, cmd.forward_m_s)), on_event=events.append)
    s.set(VelocityBodyFrd(0.5, 0.0, 0.0, 0.0), 0.0)
    for k in range(0, 126):  # 0.5 s of 250 Hz control steps
        s.step(k * 0.004)
    assert len(sent) == 13 and max(s.gaps_s) == pytest.approx(0.04) and min(s.gaps_s) == pytest.approx(0.04)
    assert [v for t, v in sent if t <= 0.3] == [0.5] * 8 and [v for t, v in sent if t > 0.3 + 1e-9] == [0.0] * 5
    s.set(VelocityBodyFrd(0.2, 0.0, 0.0, 0.0), 0.5)
    s.step(0.52)
    assert sent[-1] == (0.52, 0.2)
    assert [e["kind"] for e in events] == ["watchdog", "watchdog_cleared"] and s.trips == 1
    s.set(None, 0.6)
    s.step(0.6)
    assert sent[-1][0] == 0.52  # not streaming: the autopilot flies by itself


# --- one short evaluation ------------------------------------------------------------------


@pytest.fixture(scope="module")
def front_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    tiny = {"width_px": 160, "height_px": 120, "fx_px": 80.0, "fy_px": 80.0, "cx_px": 80.0, "cy_px": 60.0,
            "rate_hz": 10.0}  # the default field of view; 2 % headlights are ~380 px
    summary = run_eval(out, cars=["suv_a"], seeds=[0], jobs=1, sides=("front",), camera=tiny,
                       max_time_s=120.0, echo=lambda s: None)
    return out, summary


def test_the_run_folder_follows_the_contract(front_eval):
    out, _ = front_eval
    run = out / "suv_a-s0"
    meta = read_run(run)
    assert meta["complete"] and meta["mode"] == "lockstep" and meta["outcome"] == "completed"
    assert (run / "config.yaml").stat().st_size > 0
    events = read_jsonl(run / "events.jsonl")
    assert all(isinstance(e["t_s"], float) and isinstance(e["kind"], str) for e in events)
    kinds = {e["kind"] for e in events}
    assert {"state", "induced", "part_captured", "armed", "mode", "mission_complete"} <= kinds
    hulls = [e for e in events if e["kind"] == "hull"]  # the hull estimate when a (re)induction changed it
    inductions = {(e["t_s"], e["kind"]) for e in events if e["kind"] in ("induced", "reinduced")}
    assert hulls[0]["cause"] == "induced" and len(hulls) >= 2
    assert all((h["t_s"], h["cause"]) in inductions for h in hulls)
    assert all(h["source"] == "mission" and np.shape(h["hull_world_m"]) == (h["points"], 3) for h in hulls)
    for e in (e for e in events if e["kind"] in ("induced", "reinduced")):  # the fit behind each placement
        assert set(e["inliers"]) <= set(e["points_world_m"]) and len(e["inliers"]) >= 2
        assert all(np.shape(p) == (3,) for p in e["points_world_m"].values())
        assert set(e["placement"]) == {"yaw_deg", "t_m"} and np.shape(e["placement"]["t_m"]) == (3,)
    ticks = read_jsonl(run / "ticks.jsonl")
    assert ticks and all(TICK_KEYS <= set(t) for t in ticks)
    assert [t["t_s"] for t in ticks] == sorted(t["t_s"] for t in ticks)
    # the altitude floor's rangefinder height is the true height above home (the drone's centre 0.3 m
    # up at home) wherever the ground is below, from take-off on
    flying = [t for t in ticks if t["vehicle"]["armed"] and t["range_height_m"] is not None]
    assert len(flying) > 0.8 * len(ticks)
    true_h = np.array([-t["truth_ned"][2] - 0.3 for t in flying])
    err = np.array([t["range_height_m"] for t in flying]) - true_h
    assert np.median(np.abs(err)) < 0.03 and (np.abs(err) < 0.1).mean() > 0.9, np.percentile(err, [5, 50, 95])
    summary = json.loads((run / "summary.json").read_text())
    assert {"outcome", "duration_s", "collisions", "min_clearance_m", "parts", "setpoint_gap_p99_ms",
            "time_per_state_s", "mission_time_s"} <= set(summary)
    assert summary["setpoint_gap_p99_ms"] == pytest.approx(40.0, abs=0.5)  # the 25 Hz stream, as in real time
    for p in summary["parts"]:
        assert (run / p["image"]).is_file() and (run / p["image"].replace(".png", "_mask.png")).is_file()
        meta = json.loads((run / p["image"].replace(".png", ".json")).read_text())
        assert meta["part"] == p["name"] and meta["truth"]["area_pct"] == p["area_pct"]


def test_the_front_of_an_unseen_car_converges_without_collision(front_eval):
    _, summary = front_eval
    run = summary["runs"][0]
    assert [p["name"] for p in run["parts"]] == ["headlight_l", "headlight_r"]
    for p in run["parts"]:
        assert p["converged"] and p["converged_source"] == "simulator"
        assert abs(p["area_pct"] - p["area_target_pct"]) <= 0.25 * p["area_target_pct"]
        assert p["centroid_offset"] <= 0.10
    assert run["collisions"] == 0 and run["min_clearance_m"] > 0.0


def test_the_evaluation_summary_has_the_tables_numbers(front_eval):
    out, summary = front_eval
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["convergence_rate"] == summary["convergence_rate"] == 1.0
    assert on_disk["parts"] == 2 and on_disk["collisions"] == 0
    errors = [abs(p["area_pct"] - p["area_target_pct"]) for p in summary["runs"][0]["parts"]]
    assert on_disk["residual_error_pct"] == pytest.approx(np.mean(errors))
    assert on_disk["runs"][0]["run_dir"].endswith("suv_a-s0")
    table = format_table(summary)
    assert "headlight_l" in table and "TOTAL: convergence 100.00 % (2/2)" in table
    with pytest.raises(ValueError, match="already holds"):
        run_eval(out, cars=["suv_a"], jobs=1)
    with pytest.raises(ValueError, match="unknown car"):
        run_eval(out / "x", cars=["tractor"], jobs=1)


# --- the mission pieces the evaluation cars need -------------------------------------------


def test_hull_faces_move_to_their_keypoints_on_every_evaluation_car():
    """With every keypoint reconstructed (3 cm noise), each face of the corrected hull lies within
    0.15 m of the true car's; the uniformly scaled template is off by up to 1.1 m (van_b's rear)."""
    from control.pose_induction import TemplateModel, induce_vantage_poses
    from config.category import car_category
    from mission.controllers import face_corrected_hull_world
    from mission.plan import InductionConfig
    from sitl.cars.car import build_car, evaluation_car_names, load_car

    template, rng = TemplateModel.load(), np.random.default_rng(0)

    def keypoint_world(induction, name):
        return induction.template_to_world(template.keypoints[name])

    worst_before, worst_after = 0.0, 0.0
    for car in evaluation_car_names():
        model = build_car(load_car(car))  # the car at the origin: car frame = world
        points = {k: v + rng.normal(0, 0.03, 3) for k, v in model.keypoints_car_m.items()}
        ind = induce_vantage_poses(points, template, None, rng=rng)
        true_lo, true_hi = model.hull_points_car_m.min(0)[:2], model.hull_points_car_m.max(0)[:2]
        hull = face_corrected_hull_world(ind, points, keypoint_world, car_category().faces,
                                         InductionConfig().face_stretch)
        before = np.abs(np.r_[ind.hull_world_m.min(0)[:2] - true_lo, ind.hull_world_m.max(0)[:2] - true_hi])
        after = np.abs(np.r_[hull.min(0)[:2] - true_lo, hull.max(0)[:2] - true_hi])
        worst_before, worst_after = max(worst_before, before.max()), max(worst_after, after.max())
    assert worst_after <= 0.15 and worst_before > 0.5


def test_the_part_approach_slows_with_the_distance_left():
    from control.geometry import Pose
    from control.servo_task import ApproachCap, ServoContext
    from mission.plan import ImageServoConfig

    c = ImageServoConfig(approach_gain_per_s=0.8, approach_min_speed_m_s=0.1)
    fast = VelocityBodyFrd(0.9, 0.3, 0.1, 0.2)

    def ctx(area_pct, depth_m):  # a 1 % target
        return ServoContext(Pose(np.eye(3), np.zeros(3)), 0.0, area_pct, 1.0, depth_m, depth_m)

    def capped(area_pct, depth_m):
        return ApproachCap(c.approach_gain_per_s, c.approach_min_speed_m_s).apply(fast, ctx(area_pct, depth_m))

    far = capped(0.04, 3.0)  # A = A*/25: 4/5 of the 3 m left -> 2.4 m -> 1.92 m/s, no cap
    assert far == fast
    near = capped(0.64, 0.5)  # 0.5 (1 - 0.8) = 0.1 m left -> 0.08 m/s, floored at 0.1
    v = near.as_array()
    assert np.linalg.norm(v[:3]) == pytest.approx(0.1) and v[3] == pytest.approx(0.2)
    assert v[0] / v[1] == pytest.approx(3.0)  # direction kept
    d = ImageServoConfig()
    off = ApproachCap(d.approach_gain_per_s, d.approach_min_speed_m_s).apply(fast, ctx(0.64, 0.5))
    assert off == fast
