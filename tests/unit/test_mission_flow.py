"""The whole inspection on the kinematic bench: order of states, sides and parts, outputs."""

import dataclasses

import numpy as np
import pytest

from mission.observation import Action
from mission.plan import MaskTarget
from mission_bench import Bench, Doubles, vantage


def finished_bench(**kw) -> Bench:
    b = Bench(**kw)
    b.run_until(lambda o: o.finished)
    return b


@pytest.fixture(scope="module")
def happy():
    return finished_bench()


def test_algorithm_1_in_order(happy):
    states = happy.states()
    assert states[:4] == ["TAKEOFF", "OFFBOARD_START", "STEREO_INIT", "POSE_INDUCTION"]
    assert states[-2:] == ["DONE", "LAND"]
    # every captured part came from PART_IBVS -> CAPTURE -> REVERSE_PBVS
    for i, s in enumerate(states):
        if s == "CAPTURE":
            assert states[i - 1] == "PART_IBVS" and states[i + 1] == "REVERSE_PBVS"


def test_route_starts_at_the_faced_side_and_steps_to_neighbours_only(happy):
    induced = happy.events("induced")[0]
    assert induced.data["start_side"] == "front"
    route = induced.data["route"]
    assert route == ["front", "left", "back", "right"]
    ring = happy.plan.side_names
    for a, b in zip(route, route[1:]):
        assert abs(ring.index(a) - ring.index(b)) in (1, len(ring) - 1)


def test_every_planned_part_is_captured_once_in_plan_order(happy):
    asked = [p.name for s in ("front", "left", "right") for p in happy.plan.side(s).parts]
    captured = [e.part for e in happy.events("part_captured")]
    assert captured == asked
    done = happy.events("mission_complete")[0]
    assert done.data["captured"] == asked and done.data["skipped"] == []


def test_captures_report_the_area_and_offset_that_converged(happy):
    for e in happy.events("part_captured"):
        spec = next(p for s in happy.plan.sides for p in s.parts if p.name == e.part)
        assert abs(e.data["area_pct"] - spec.area_pct) < 0.1 * spec.area_pct
        assert e.data["centroid_offset_pct"] < happy.cfg.part_ibvs.centroid_tol_pct


def test_the_image_servo_states_output_their_measurement_against_the_bands(happy):
    """What ticks.jsonl's "servo" holds: per Part-IBVS frame the area and centroid against their bands; the
    frame that converged is the last of converged_frames near ones in a row; no servo outside IBVS states."""
    c = happy.cfg.part_ibvs
    part = [o for o in happy.outputs if o.state == "PART_IBVS"]
    assert part and sum(o.servo is not None for o in part) >= 0.5 * len(part)  # none before a part's first frame
    for o in (o for o in part if o.servo is not None):
        s = o.servo
        assert s["near"] == (not s["guided"] and s["offset_pct"] < s["centroid_tol_pct"]
                             and s["area_error_pct_of_target"] < s["area_tol_pct"])
        assert s["area_error_pct_of_target"] == pytest.approx(
            100 * abs(s["area_pct"] - s["target_area_pct"]) / s["target_area_pct"])
    last = [o.servo for i, o in enumerate(happy.outputs) if o.state == "CAPTURE"  # the tick that converged
            and happy.outputs[i - 1].state == "PART_IBVS"]
    assert last and all(s["near"] and s["count"] >= c.converged_frames for s in last)
    assert all(o.servo is None for o in happy.outputs if o.state in ("TAKEOFF", "SIDE_PBVS", "REVERSE_PBVS"))


def test_side_changes_fly_through_one_corner_waypoint(happy):
    # front -> left -> back -> right: three side changes, one corner each
    assert len(happy.events("waypoint_reached")) == 3


def test_actions_are_sent_once_each_in_order(happy):
    actions = [o.action for o in happy.outputs if o.action is not Action.NONE]
    n_parts = len(happy.events("part_captured"))
    assert actions == [Action.TAKEOFF, Action.START_OFFBOARD] + [Action.CAPTURE] * n_parts + [Action.LAND]


def test_offboard_states_always_command_and_commands_are_saturated(happy):
    sp = happy.cfg.speeds
    for o in happy.outputs:
        if happy.mission.table[o.state].commands:
            assert o.command is not None, o.state
        if o.command is not None:
            v = o.command.as_array()
            assert np.hypot(v[0], v[1]) <= sp.max_xy_m_s + 1e-9
            assert abs(v[2]) <= sp.max_z_m_s + 1e-9
            assert abs(v[3]) <= np.radians(sp.max_yaw_rate_deg_s) + 1e-9


def test_part_servo_gets_the_desired_area_and_a_depth_from_the_reconstruction(happy):
    areas = {t.area_pct for t, _ in happy.doubles.servo_calls}
    assert areas == {1.0, 2.0, 10.0}
    # no keypoint was triangulated at a part, so the depth is to the car centre: 1-6 m here
    assert all(0.3 <= d <= 7.0 for _, d in happy.doubles.servo_calls)


def test_the_hull_estimate_is_given_once_induced(happy):
    hulls = [o.hull_world_m for o in happy.outputs]
    first = next(i for i, h in enumerate(hulls) if h is not None)
    assert happy.outputs[first].state in ("POSE_INDUCTION", "SIDE_PBVS")
    assert all(h is not None for h in hulls[first:])


def test_stereo_moves_sideways_by_the_baseline(happy):
    b = happy.cfg.stereo.baselines_m[0]
    ticks = [o for o in happy.outputs if o.state == "STEREO_INIT" and o.command.right_m_s != 0]
    assert ticks and all(o.command.forward_m_s == 0 and o.command.yaw_rate_rad_s == 0 for o in ticks)
    moved = sum(o.command.right_m_s for o in ticks) * happy.dt_s
    assert abs(moved - b) <= happy.cfg.stereo.baseline_tol_m + happy.cfg.stereo.speed_m_s * happy.dt_s


def test_return_instead_of_land():
    b = finished_bench(landing={"behaviour": "return"})
    assert b.states()[-2:] == ["DONE", "RETURN"]
    assert b.outputs[-1].action is Action.NONE and Action.RETURN in [o.action for o in b.outputs]


def test_same_observations_same_mission():
    a, b = Bench(seed=3), Bench(seed=3)
    for _ in range(400):
        oa, ob = a.tick(), b.tick()
        assert oa.state == ob.state and oa.part == ob.part and oa.action == ob.action
        assert (oa.command is None) == (ob.command is None)
        if oa.command is not None:
            assert np.array_equal(oa.command.as_array(), ob.command.as_array())


def test_side_ibvs_runs_when_the_side_has_a_car_mask_target():
    bench = Bench()
    sides = tuple(dataclasses.replace(s, car_mask_target=MaskTarget(0.0, 0.0, 20.0))
                  if s.name == "front" else s for s in bench.plan.sides)
    bench = Bench(plan=dataclasses.replace(bench.plan, sides=sides))
    bench.run_until(lambda o: o.finished)
    states = bench.states()
    i = states.index("SIDE_IBVS")
    assert states[i - 1] == "SIDE_PBVS" and states[i + 1] == "PART_IBVS"
    assert states.count("SIDE_IBVS") == 1  # only the front has a target
    assert MaskTarget(0.0, 0.0, 20.0) in {t for t, _ in bench.doubles.servo_calls}


def test_start_beside_the_car_visits_the_shorter_way_round():
    doubles = Doubles()
    bench = Bench(doubles=doubles)
    left = vantage(-np.pi / 2)
    bench.pose = dataclasses.replace(bench.pose, north_m=float(left.t[0]), east_m=float(left.t[1]))
    bench.run_until(lambda o: o.finished)
    assert bench.events("induced")[0].data["route"] == ["left", "front", "right"]


def test_start_offboard_comes_with_a_hover_setpoint(happy):
    """PX4 enters offboard only while setpoints already stream: the action carries zero velocity."""
    out = next(o for o in happy.outputs if o.action is Action.START_OFFBOARD)
    assert out.command is not None and not np.any(out.command.as_array())
    assert all(o.command is None for o in happy.outputs if o.state == "TAKEOFF")


def test_time_must_not_go_back():
    b = Bench()
    b.tick()
    b.time_s -= 1.0
    with pytest.raises(ValueError, match="time went back"):
        b.tick()


def test_reestimation_adds_keypoints_seen_later_from_far_enough():
    b = Bench(induction={"reestimate": True, "reestimate_min_baseline_m": 0.5})
    b.run_to_state("SIDE_PBVS")
    first = set(b.doubles.induce_calls[0]["points"])
    b.keypoint_conf = np.r_[np.zeros(6), np.ones(3), np.zeros(5)]  # 3 keypoints not triangulated yet
    b.run_until(lambda o: bool(b.events("reinduced")), max_s=60.0)
    added = set(b.events("reinduced")[0].data["added"])
    names = b.plan.category.keypoint_names
    assert added == set(names[6:9]) and not added & first
    assert set(b.doubles.induce_calls[-1]["points"]) == first | added


def test_reestimation_is_on_in_the_shipped_mission_and_can_be_turned_off():
    # On by default: re-triangulated face keypoints correct the hull estimate
    # (mission.controllers.face_corrected_hull_world) before the drone comes close to a part.
    assert Bench().cfg.induction.reestimate
    b = Bench(induction={"reestimate": False})
    b.run_to_state("SIDE_PBVS")
    b.keypoint_conf = np.ones(14)  # new keypoints in view, from many places
    b.run_until(lambda o: o.finished)
    assert len(b.doubles.induce_calls) == 1 and not b.events("reinduced")


def test_each_entry_action_goes_out_on_its_own_tick_even_when_already_airborne():
    b = Bench()
    b.vehicle = dataclasses.replace(b.vehicle, armed=True, in_air=True)
    b.pose = dataclasses.replace(b.pose, down_m=-b.cfg.takeoff.altitude_m)
    assert b.tick().action is Action.TAKEOFF
    out = b.tick()
    assert out.state == "OFFBOARD_START" and out.action is Action.START_OFFBOARD


def test_events_are_json_lines(happy):
    import json
    lines = [json.dumps(e.as_dict()) for o in happy.outputs for e in o.events]
    kinds = {json.loads(s)["kind"] for s in lines}
    assert {"state", "induced", "part_captured", "mission_complete"} <= kinds


def test_takeoff_counts_the_height_from_where_the_drone_rests_not_from_the_odometry_origin():
    # A real PX4 (SIH, loaded machine): the EKF origin lay 0.84 m above the ground the drone stood on, and
    # PX4 climbed to MIS_TAKEOFF_ALT above that home; the mission waited for 2.2 m above the origin until
    # its takeoff timeout (tests/e2e/test_px4_sitl.py).
    b = Bench()
    rest_down = 0.84
    b.pose = dataclasses.replace(b.pose, down_m=rest_down)
    assert b.tick().action is Action.TAKEOFF
    b.vehicle = dataclasses.replace(b.vehicle, armed=True, in_air=True)
    b.pose = dataclasses.replace(b.pose, down_m=rest_down - b.cfg.takeoff.altitude_m + 0.1)
    assert b.tick().state == "OFFBOARD_START"
    low = Bench()
    low.pose = dataclasses.replace(low.pose, down_m=rest_down)
    low.tick()
    low.vehicle = dataclasses.replace(low.vehicle, armed=True, in_air=True)
    low.pose = dataclasses.replace(low.pose, down_m=rest_down - 1.0)  # 1 m up: not there yet
    assert all(low.tick().state == "TAKEOFF" for _ in range(5))
