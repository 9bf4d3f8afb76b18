"""The mission with the real control laws, closed in lockstep on the simulator with oracle perception.

An evaluation car that is not the template (suv_a), the front side only (the
whole car takes ~130 s of flight, ~30 s here; see the report of mission/),
320x240 camera at 10 Hz, from a start in front of the car. It flies through the
lockstep runner (app/drivers/lockstep.py), i.e. the tick core every driver uses: telemetry
-> Observation (detections paired with the odometry at their capture time) ->
Mission.step -> safety filter -> actions and body-velocity setpoints.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.drivers.lockstep import run_lockstep

pytestmark = pytest.mark.slow

SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0, "rate_hz": 10.0}


@pytest.fixture(scope="module")
def front_of_suv(tmp_path_factory):
    out = tmp_path_factory.mktemp("front_of_suv")
    summary = run_lockstep("suv_a", 1, out_dir=out, sides=("front",), camera=SMALL_CAMERA, max_time_s=90.0,
                           start=(7.0, 0.5, np.pi))
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    return summary, events


def of_kind(events, kind):
    return [e for e in events if e["kind"] == kind and e.get("source") == "mission"]


def test_the_front_of_an_unseen_car_is_inspected_and_the_drone_lands(front_of_suv):
    summary, events = front_of_suv
    assert summary["outcome"] == "completed" and summary["final_state"] == "LAND"
    assert [e["part"] for e in of_kind(events, "part_captured")] == ["headlight_l", "headlight_r"]
    assert of_kind(events, "induced")[0]["start_side"] == "front"
    # the shipped mission fits the template library, and an SUV is placed as its SUV member
    assert of_kind(events, "induced")[0]["template"] == "suv"
    assert not of_kind(events, "abort") and not of_kind(events, "timeout")


def test_captures_meet_the_evaluation_criterion(front_of_suv):
    """docs/design.md "Evaluation": centroid within 10 % of the half-image and |A - A*| <= 0.25 A*."""
    _, events = front_of_suv
    for e in of_kind(events, "part_captured"):
        assert e["centroid_offset_pct"] <= 10.0
        assert abs(e["area_pct"] - 2.0) <= 0.25 * 2.0


def test_no_collision_on_the_way(front_of_suv):
    summary, _ = front_of_suv
    assert summary["collisions"] == 0 and summary["min_clearance_m"] > 0.0
