"""The mission with the real control laws, closed in lockstep on the simulator with oracle perception.

An evaluation car that is not the template (suv_a), the front side only (the
whole car takes ~130 s of flight, ~30 s here; see the report of mission/),
320x240 camera at 10 Hz. The loop is a minimal runner: telemetry -> Observation
(detections paired with the odometry at their capture time) -> Mission.step ->
actions and body-velocity setpoints to the simulator's autopilot port.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.lockstep import act, restrict_sides, velocity_setpoint
from app.oracle_truth import SimWorldTruth
from config import load_sim_config, replace_from_dict
from control.geometry import PinholeCamera, quat_to_R, yaw_of
from control.types import PoseNed
from mission.machine import Mission
from mission.observation import Action, Observation, VehicleStatus
from mission.plan import load_mission
from mission.wiring import controllers_from_control
from perception.oracle import OraclePerception
from config.category import car_category
from sitl.types import FlightMode, LandedState
from sitl.world import SimWorld

MISSION_DT_S = 0.05
SMALL_CAMERA = {"width_px": 320, "height_px": 240, "fx_px": 160.0, "fy_px": 160.0,
                "cx_px": 160.0, "cy_px": 120.0, "rate_hz": 10.0}


def fly(car: str, sides: tuple[str, ...], max_s: float, seed: int = 1):
    sim = replace_from_dict(load_sim_config(), {"camera": SMALL_CAMERA})
    world = SimWorld(sim, car, start=(7.0, 0.5, np.pi), seed=seed)  # in front of the car
    truth = SimWorldTruth(world)
    oracle = OraclePerception(truth, car_category())
    camera = PinholeCamera.from_config(sim.camera)
    plan, cfg = load_mission()
    plan = restrict_sides(plan, sides)
    mission = Mission(plan, cfg, camera, controllers_from_control(camera, sim.camera), seed=seed)
    port, history, det, det_pose, command, next_s = world.port, {}, None, None, None, 0.0
    outputs, clearance = [], np.inf
    while world.time_s < max_s:
        world.step()
        now, tel = world.time_s, port.telemetry()
        pose = PoseNed(*tel.position_m, yaw_of(quat_to_R(tel.attitude_quat_wxyz)))
        history[round(now, 6)] = pose
        for f in truth.poll_frames():  # late frames: pair with the odometry at capture time
            det = oracle.process(f.rgb, f.stamp_s, f.index)
            det_pose = history[min(history, key=lambda k: abs(k - f.stamp_s))]
        for k in sorted(history)[:-100]:
            del history[k]
        if command is not None:  # the setpoint streamer, at the control rate
            port.offboard_setpoint(now, velocity_setpoint(command))
        if now + 1e-9 < next_s:
            continue
        next_s += MISSION_DT_S
        vehicle = VehicleStatus(tel.armed, tel.landed_state not in (LandedState.ON_GROUND, LandedState.UNDEFINED),
                                tel.mode == FlightMode.OFFBOARD, tel.battery_remaining_pct)
        out = mission.step(Observation(now, pose, det, det_pose if det is not None else None, vehicle))
        outputs.append(out)
        clearance = min(clearance, world.clearance_m())
        act(port, out.action, now, cfg.takeoff.altitude_m, out.command)
        offboard = tel.mode == FlightMode.OFFBOARD or out.action is Action.START_OFFBOARD
        command = out.command if offboard and out.command is not None else None
        if out.finished:
            break
    return mission, outputs, world, clearance


@pytest.fixture(scope="module")
def front_of_suv():
    return fly("suv_a", ("front",), max_s=90.0)


def events(outputs, kind):
    return [e for o in outputs for e in o.events if e.kind == kind]


def test_the_front_of_an_unseen_car_is_inspected_and_the_drone_lands(front_of_suv):
    mission, outputs, world, _ = front_of_suv
    assert outputs[-1].finished and outputs[-1].state == "LAND"
    assert [e.part for e in events(outputs, "part_captured")] == ["headlight_l", "headlight_r"]
    assert events(outputs, "induced")[0].data["start_side"] == "front"
    assert not events(outputs, "abort") and not events(outputs, "timeout")


def test_captures_meet_the_evaluation_criterion(front_of_suv):
    """DESIGN "Evaluation": centroid within 10 % of the half-image and |A - A*| <= 0.25 A*."""
    mission, outputs, _, _ = front_of_suv
    for e in events(outputs, "part_captured"):
        assert e.data["centroid_offset_pct"] <= 10.0
        assert abs(e.data["area_pct"] - 2.0) <= 0.25 * 2.0


def test_no_collision_on_the_way(front_of_suv):
    _, _, world, clearance = front_of_suv
    assert world.collision_count == 0 and clearance > 0.0
