"""Every failure transition and every state's timeout, driven by synthetic observations."""

import dataclasses

import numpy as np
import pytest

from control.types import VelocityBodyFrd
from mission.observation import Action
from mission_bench import Bench, FakeInduction

FLYING = ["OFFBOARD_START", "STEREO_INIT", "SIDE_PBVS", "PART_IBVS", "CAPTURE", "REVERSE_PBVS"]


def set_vehicle(bench, **kw):
    bench.vehicle = dataclasses.replace(bench.vehicle, **kw)


def abort_reason(bench) -> str:
    return bench.events("abort")[-1].data["reason"]


# --- abort pre-empts every flying state ------------------------------------------------------


@pytest.mark.parametrize("state", ["TAKEOFF"] + FLYING)
@pytest.mark.parametrize("cause, words", [
    ({"operator_abort": True}, "operator abort"),
    ({"battery_pct": 12.0}, "battery 12 %"),
])
def test_abort_holds_then_lands_from_every_state(state, cause, words):
    b = Bench()
    if state != "TAKEOFF":
        b.run_to_state(state)
    set_vehicle(b, **cause)
    out = b.tick()
    assert out.state == "ABORT" and out.action is Action.HOLD and out.command is None
    assert words in abort_reason(b)
    held = b.run_to_state("LAND", max_s=10.0)
    assert held.action is Action.LAND
    assert b.events("state")[-1].time_s - b.events("abort")[-1].time_s >= b.cfg.abort.hold_s - 1e-9


def test_link_loss_aborts_only_after_link_lost_s():
    b = Bench()
    b.run_to_state("SIDE_PBVS")
    set_vehicle(b, link_ok=False)
    lost = b.time_s
    out = b.run_to_state("ABORT", max_s=5.0)
    assert out.time_s - lost >= b.cfg.abort.link_lost_s - 1e-9
    assert "link lost" in abort_reason(b)


def test_a_short_link_dropout_does_not_abort():
    b = Bench()
    b.run_to_state("SIDE_PBVS")
    set_vehicle(b, link_ok=False)
    for _ in range(int(0.5 * b.cfg.abort.link_lost_s / b.dt_s)):
        b.tick()
    set_vehicle(b, link_ok=True)
    b.run_until(lambda o: o.finished)
    assert not b.events("abort")


def test_leaving_offboard_aborts():
    b = Bench()
    b.run_to_state("PART_IBVS")
    set_vehicle(b, offboard_active=False)
    assert b.tick().state == "ABORT" and "left offboard" in abort_reason(b)


def test_abort_before_takeoff_still_ends_landed():
    b = Bench()
    set_vehicle(b, operator_abort=True)
    out = b.run_until(lambda o: o.finished, max_s=10.0)
    assert out.state == "LAND"


# --- stereo initialisation and pose induction --------------------------------------------------


def test_too_few_common_keypoints_retries_with_the_next_baseline_the_other_way():
    b = Bench()
    b.run_to_state("STEREO_INIT")
    b.run_until(lambda o: bool(b.events("stereo_view")))  # view a taken
    b.keypoint_conf = np.r_[np.ones(2), np.zeros(12)]  # view b: 2 < min_keypoints
    b.run_until(lambda o: b.mission.progress.stereo_attempt == 1)
    assert b.mission.state == "STEREO_INIT"
    assert b.mission.scratch["baseline_m"] == b.cfg.stereo.baselines_m[1]
    assert b.mission.scratch["sign"] == -1.0


def test_view_b_waits_for_a_frame_that_labels_the_car_as_view_a_did():
    b = Bench()
    b.run_to_state("STEREO_INIT")
    b.run_until(lambda o: bool(b.events("stereo_view")))  # view a taken
    good = b.keypoint_conf.copy()
    b.keypoint_conf = np.r_[np.zeros(6), np.ones(3), np.zeros(5)]  # flipped labelling: nothing in common
    b.run_until(lambda o: b.mission.scratch.get("phase") == "view_b")
    wait = b.cfg.stereo.settle_s + 0.5 * b.cfg.stereo.view_b_wait_s
    b.run_until(lambda o: o.time_s >= b.mission.scratch["stopped_s"] + wait)
    assert len(b.events("stereo_view")) == 1  # still looking
    b.keypoint_conf = good
    b.run_to_state("POSE_INDUCTION", max_s=2.0)
    assert b.events("stereo_view")[-1].data["common_keypoints"] == 6
    assert b.mission.progress.stereo_attempt == 0


def test_stereo_fails_with_every_baseline_then_aborts():
    b = Bench()
    b.run_to_state("STEREO_INIT")
    b.run_until(lambda o: bool(b.events("stereo_view")))
    b.keypoint_conf = np.r_[np.ones(2), np.zeros(12)]  # 2 < min_keypoints (3) in view b
    b.run_until(lambda o: len(b.events("stereo_view")) == 2)
    b.keypoint_conf = np.zeros(14)  # nothing confident any more: view a never comes
    b.run_to_state("ABORT", max_s=200.0)
    assert "every baseline" in abort_reason(b)
    assert b.mission.progress.stereo_attempt == len(b.cfg.stereo.baselines_m)


@pytest.mark.parametrize("spoil, words", [
    (lambda d: setattr(d, "tri_ok", False), "triangulated points"),
    (lambda d: setattr(d, "induce_error", "degenerate keypoints"), "degenerate keypoints"),
    (lambda d: setattr(d, "induction", FakeInduction(residual_m=0.9)), "residual"),
    (lambda d: setattr(d, "induction", None), "residual"),
])
def test_pose_induction_failure_retries_stereo(spoil, words):
    b = Bench()
    spoil(b.doubles)
    out = b.run_until(lambda o: b.mission.progress.stereo_attempt == 1)
    assert out.state == "STEREO_INIT"
    assert words in b.events("induction_failed")[0].data["reason"]
    assert b.states()[-2:] == ["POSE_INDUCTION", "STEREO_INIT"]


def test_induction_is_asked_with_the_configured_method():
    b = Bench(induction={"method": "axis"})
    b.run_to_state("SIDE_PBVS")
    assert [c["method"] for c in b.doubles.induce_calls] == ["axis"]


# --- perception lost -------------------------------------------------------------------------


def lose_part(b):
    """The part's mask and its keypoint gone (a keypoint alone would guide the approach)."""
    b.run_to_state("PART_IBVS")
    b.part_area_pct = 0.0
    cat = b.plan.category
    b.keypoint_conf[cat.keypoint_id(cat.keypoint_of_instance(b.mission.part))] = 0.0
    return b.mission.part


def test_target_unseen_for_lost_after_s_goes_to_perception_lost():
    b = Bench()
    part = lose_part(b)
    t0 = b.time_s
    out = b.run_to_state("PERCEPTION_LOST", max_s=5.0)
    assert out.part == part and out.time_s - t0 >= b.cfg.perception_lost.lost_after_s - b.dt_s
    assert out.command == VelocityBodyFrd.zero()


def test_target_seen_again_while_waiting_resumes_the_part():
    b = Bench()
    part = lose_part(b)
    b.run_to_state("PERCEPTION_LOST", max_s=5.0)
    b.part_area_pct = None
    out = b.tick()
    assert out.state == "PART_IBVS" and out.part == part
    assert b.mission.progress.retries.get(part, 0) == 0
    assert b.events("perception_regained")


def test_still_lost_backs_off_retries_once_then_skips():
    b = Bench()
    part = lose_part(b)
    b.run_to_state("PERCEPTION_LOST", max_s=5.0)
    b.run_to_state("PART_IBVS", max_s=30.0)  # waited, backed off to the vantage, retry
    assert b.events("back_off") and b.mission.progress.retries[part] == 1
    out = b.run_to_state("REVERSE_PBVS", max_s=30.0)  # lost again: no retry left
    assert part in [e.part for e in b.events("part_skipped")]
    assert out.part == part
    b.part_area_pct = None
    b.run_until(lambda o: o.finished)
    done = b.events("mission_complete")[0].data
    assert done["skipped"] == [part] and part not in done["captured"]


def test_side_ibvs_without_a_car_mask_moves_on_to_the_parts():
    b = Bench()
    from mission.plan import MaskTarget
    sides = tuple(dataclasses.replace(s, car_mask_target=MaskTarget(0.0, 0.0, 20.0))
                  for s in b.plan.sides)
    b = Bench(plan=dataclasses.replace(b.plan, sides=sides))
    b.run_to_state("SIDE_IBVS")
    b.car_area_pct = 0.0
    b.part_area_pct = 0.0
    b.detections_on = True
    out = b.run_to_state("PART_IBVS", max_s=5.0)
    assert b.events("side_ibvs_lost") and out.part == b.plan.side("front").parts[0].name


# --- one timeout per state -------------------------------------------------------------------


def stall_pbvs(b):
    b.doubles.pbvs_gain = 0.0
    b.pose = dataclasses.replace(b.pose, east_m=b.pose.east_m + 1.0)  # away from any goal


TIMEOUTS = [
    # state, cfg section, how to stall it, where it goes after TIMEOUT's hover
    ("TAKEOFF", "takeoff", lambda b: setattr(b, "_act", lambda a: None), "ABORT"),
    ("OFFBOARD_START", "offboard",
     lambda b: setattr(b, "_act", lambda a, f=b._act: None if a is Action.START_OFFBOARD else f(a)),
     "ABORT"),
    ("STEREO_INIT", "stereo", lambda b: setattr(b, "keypoint_conf", np.zeros(14)), "STEREO_INIT"),
    ("SIDE_PBVS", "side_pbvs", stall_pbvs, "SIDE_PBVS"),
    ("SIDE_IBVS", "side_ibvs", lambda b: setattr(b, "car_area_pct", 5.0), "PART_IBVS"),
    ("PART_IBVS", "part_ibvs", lambda b: setattr(b, "part_area_pct", 0.5), "REVERSE_PBVS"),
    ("CAPTURE", "capture", None, "REVERSE_PBVS"),
    ("REVERSE_PBVS", "reverse_pbvs", stall_pbvs, "PART_IBVS"),
    ("PERCEPTION_LOST", "perception_lost", None, "REVERSE_PBVS"),
]


def bench_for_timeout(state: str) -> Bench:
    from mission.plan import MaskTarget
    kw = {}
    if state == "CAPTURE":
        kw["capture"] = {"hold_s": 10.0, "timeout_s": 1.0}
    if state == "PERCEPTION_LOST":
        kw["perception_lost"] = {"timeout_s": 1.0, "wait_s": 5.0}
    b = Bench(**kw)
    if state == "SIDE_IBVS":
        sides = tuple(dataclasses.replace(s, car_mask_target=MaskTarget(0.0, 0.0, 20.0))
                      for s in b.plan.sides)
        b = Bench(plan=dataclasses.replace(b.plan, sides=sides))
    if state == "PERCEPTION_LOST":
        lose_part(b)
    return b


@pytest.mark.parametrize("state, section, stall, after", TIMEOUTS, ids=[t[0] for t in TIMEOUTS])
def test_each_state_times_out(state, section, stall, after):
    b = bench_for_timeout(state)
    if state == "TAKEOFF":
        stall(b)
        b.tick()
    else:
        if state == "OFFBOARD_START":
            stall(b)
        b.run_to_state(state)
        if stall is not None and state != "OFFBOARD_START":
            stall(b)
    entered = b.time_s - b.dt_s
    timeout_s = getattr(b.cfg, section).timeout_s
    out = b.run_to_state("TIMEOUT", max_s=timeout_s + 5.0)
    assert out.time_s - entered == pytest.approx(timeout_s, abs=2 * b.dt_s)
    assert b.events("timeout")[-1].state == state
    nxt = b.run_until(lambda o: o.state != "TIMEOUT", max_s=5.0)
    assert nxt.state == after
    assert nxt.time_s - out.time_s >= b.cfg.timeout.hover_s - 1e-9


def test_a_side_pbvs_timeout_skips_that_sides_parts():
    b = Bench()
    b.run_to_state("SIDE_PBVS")
    stall_pbvs(b)
    b.run_to_state("TIMEOUT", max_s=100.0)
    b.doubles.pbvs_gain = 1.0
    b.run_until(lambda o: o.finished)
    skipped = [e.part for e in b.events("part_skipped")]
    assert skipped == [p.name for p in b.plan.side("front").parts]
    assert b.events("mission_complete")[0].data["captured"] == [
        p.name for s in ("left", "right") for p in b.plan.side(s).parts]


def test_a_part_timeout_skips_only_that_part():
    b = Bench()
    part = b.run_to_state("PART_IBVS").part
    b.part_area_pct = 0.5  # seen, but never at the desired area
    b.run_to_state("TIMEOUT", max_s=100.0)
    b.part_area_pct = None
    b.run_until(lambda o: o.finished)
    assert [e.part for e in b.events("part_skipped")] == [part]


def test_a_side_without_an_induced_vantage_is_skipped_with_its_parts():
    b = Bench()
    ind = b.doubles.induction
    b.doubles.induction = dataclasses.replace(
        ind, vantage_T_world_cam={k: v for k, v in ind.vantage_T_world_cam.items() if k != "left"})
    b.run_until(lambda o: o.finished)
    assert [e.part for e in b.events("part_skipped")] == [p.name for p in b.plan.side("left").parts]
    assert b.events("mission_complete")[0].data["captured"] == [
        p.name for s in ("front", "right") for p in b.plan.side(s).parts]
    assert any(e.kind == "state_skipped" and e.state == "SIDE_PBVS" for e in b.events("state_skipped"))
