"""The simulated PX4: modes, arming, offboard and its loss failsafe, land, RTL, battery failsafes.

Everything runs in lockstep simulated time through SimVehicle (the AutopilotPort).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from config import load_sim_config, replace_from_dict
from control.geometry import yaw_of
from sitl.types import CommandResult, FlightMode, LandedState, OffboardSetpoint, SetpointFrame
from sitl.physics.vehicle import SimVehicle, standalone_vehicle

CFG = load_sim_config()
DT = CFG.world.control_dt_s


class Flight:
    """A vehicle and its clock; ``fly`` steps it, streaming an optional setpoint, logging events."""

    def __init__(self, cfg=CFG, seed: int = 0):
        self.v: SimVehicle = standalone_vehicle(cfg, seed)
        self.t = 0.0
        self.events = []

    def fly(self, seconds: float, setpoint: OffboardSetpoint | None = None, until=None) -> None:
        for _ in range(int(round(seconds / DT))):
            if setpoint is not None:
                self.v.offboard_setpoint(self.t, setpoint)
            self.v.step(self.t)
            self.t += DT
            self.events += self.v.pop_events()
            if until is not None and until(self):
                return

    def kinds(self, kind: str) -> list:
        return [e for e in self.events if e.kind == kind]

    def airborne(self, alt_m: float | None = None) -> "Flight":
        assert self.v.arm(self.t).ok
        assert self.v.takeoff(self.t, alt_m).ok
        self.fly(10.0, until=lambda f: f.v.telemetry().mode == FlightMode.HOLD)
        self.fly(1.0)
        return self

    def offboard(self, sp: OffboardSetpoint) -> None:
        self.v.offboard_setpoint(self.t, sp)
        reply = self.v.set_mode(self.t, FlightMode.OFFBOARD)
        assert reply.ok, reply.reason


def body_vel(fwd=0.0, right=0.0, down=0.0, yaw_rate=0.0) -> OffboardSetpoint:
    return OffboardSetpoint(SetpointFrame.BODY_NED, velocity_m_s=(fwd, right, down), yaw_rate_rad_s=yaw_rate)


# --- takeoff, hold, land -------------------------------------------------------------------


def test_takeoff_reaches_mis_takeoff_alt_then_holds():
    f = Flight()
    assert f.v.set_param("MIS_TAKEOFF_ALT", 3.0)
    assert f.v.telemetry().mode == FlightMode.POSCTL and f.v.telemetry().landed_state == LandedState.ON_GROUND
    f.airborne()
    tel = f.v.telemetry()
    assert tel.mode == FlightMode.HOLD and tel.landed_state == LandedState.IN_AIR and tel.armed
    assert -tel.position_m[2] == pytest.approx(3.0, abs=0.15)
    modes = [e.detail["mode"] for e in f.kinds("mode")]
    assert modes == ["TAKEOFF", "HOLD"]
    z0 = f.v.truth().position_m[2]
    f.fly(10.0)  # hover: altitude held (truth moves only with odometry drift)
    assert abs(f.v.truth().position_m[2] - z0) < 0.1
    assert np.linalg.norm(f.v.truth().velocity_m_s) < 0.05


def test_hold_and_land_just_after_lift_off_descend_under_control():
    """FIX: a HOLD then LAND 0.1 m into a take-off (the app's worker died at take-off) found the vehicle still
    "on the ground" (below AIRBORNE_HEIGHT_M) and idled its motors: it dropped back at 1.5 m/s."""
    f = Flight()
    z_rest = f.v.truth().position_m[2]
    assert f.v.arm(f.t).ok and f.v.takeoff(f.t, None).ok
    f.fly(5.0, until=lambda f: z_rest - f.v.truth().position_m[2] > 0.1)
    assert z_rest - f.v.truth().position_m[2] > 0.1 and f.v.telemetry().landed_state != LandedState.ON_GROUND
    assert f.v.set_mode(f.t, FlightMode.HOLD).ok and f.v.land(f.t).ok
    fastest_down = 0.0
    for _ in range(int(8.0 / DT)):
        f.fly(DT)
        fastest_down = max(fastest_down, float(f.v.truth().velocity_m_s[2]))
    assert fastest_down < CFG.autopilot.land_speed_m_s + 0.3, fastest_down  # a controlled descent
    assert f.v.telemetry().landed_state == LandedState.ON_GROUND


def test_takeoff_to_given_altitude_and_arming_in_takeoff_mode():
    f = Flight()
    assert f.v.takeoff(f.t, 4.0).ok  # disarmed: PX4 switches to TAKEOFF and waits for arming
    f.fly(0.5)
    assert f.v.telemetry().landed_state == LandedState.ON_GROUND
    assert f.v.arm(f.t).ok
    f.fly(10.0, until=lambda f: f.v.telemetry().mode == FlightMode.HOLD)
    assert -f.v.telemetry().position_m[2] == pytest.approx(4.0, abs=0.2)


def test_land_detects_landing_and_disarms():
    f = Flight().airborne()
    assert f.v.disarm(f.t).result == CommandResult.DENIED  # not in the air
    assert f.v.land(f.t).ok
    f.fly(1.0)
    assert f.v.telemetry().landed_state == LandedState.LANDING
    assert f.v.truth().velocity_m_s[2] == pytest.approx(CFG.autopilot.land_speed_m_s, abs=0.1)
    f.fly(12.0)
    tel = f.v.telemetry()
    assert not tel.armed and tel.landed_state == LandedState.ON_GROUND
    assert len(f.kinds("landed")) == 1
    landed_t = f.kinds("landed")[0].time_s
    disarm = [e for e in f.kinds("armed") if not e.detail["armed"]][0]
    assert disarm.time_s - landed_t == pytest.approx(CFG.autopilot.disarm_after_land_s, abs=0.05)
    assert f.v.truth().position_m[2] == pytest.approx(-CFG.drone.radius_m, abs=0.02)  # on the ground


def test_armed_on_ground_without_takeoff_auto_disarms():
    f = Flight()
    assert f.v.set_param("COM_DISARM_PRFLT", 3.0)
    assert f.v.arm(f.t).ok
    f.fly(2.5)
    assert f.v.telemetry().armed and f.v.truth().position_m[2] > -CFG.drone.radius_m - 0.01  # idling
    f.fly(1.0)
    assert not f.v.telemetry().armed


# --- offboard ------------------------------------------------------------------------------


@pytest.mark.parametrize("sp, expect_body", [
    (body_vel(fwd=1.0), (1.0, 0.0, 0.0)),
    (body_vel(right=1.0), (0.0, 1.0, 0.0)),
    (body_vel(down=0.5), (0.0, 0.0, 0.5)),
])
def test_body_velocity_setpoints_follow_the_heading(sp, expect_body):
    f = Flight().airborne(alt_m=5.0)
    heading = math.radians(90)  # face east: body forward = NED east
    f.offboard(OffboardSetpoint(SetpointFrame.LOCAL_NED, velocity_m_s=(0, 0, 0), yaw_rad=heading))
    f.fly(4.0, OffboardSetpoint(SetpointFrame.LOCAL_NED, velocity_m_s=(0, 0, 0), yaw_rad=heading))
    f.fly(3.0, sp)
    R = f.v.truth().R_world_body
    v_body = R.T @ f.v.truth().velocity_m_s
    np.testing.assert_allclose(v_body, expect_body, atol=0.08)
    assert f.v.telemetry().mode == FlightMode.OFFBOARD


def test_forward_speed_settles_like_px4_within_two_seconds():
    f = Flight().airborne()
    f.offboard(body_vel())
    f.fly(2.0, body_vel(fwd=1.0))
    speed = np.linalg.norm(f.v.truth().velocity_m_s)
    assert 0.8 <= speed <= 1.05


def test_yaw_rate_setpoint_turns_about_180_deg_in_4_s():
    f = Flight().airborne()
    f.offboard(body_vel())
    yaws = []
    for _ in range(int(4.0 / 0.1)):
        f.fly(0.1, body_vel(yaw_rate=math.radians(45)))
        yaws.append(yaw_of(f.v.truth().R_world_body))
    turned = math.degrees(np.unwrap(yaws)[-1] - np.unwrap(yaws)[0]) + 45 * 0.1
    assert 165 <= turned <= 182


def test_local_ned_velocity_and_speed_limit_param():
    f = Flight().airborne()
    assert f.v.set_param("MPC_XY_VEL_MAX", 2.0)
    sp = OffboardSetpoint(SetpointFrame.LOCAL_NED, velocity_m_s=(-3.0, 3.0, 0.0), yaw_rate_rad_s=0.0)
    f.offboard(sp)
    f.fly(5.0, sp)
    v = f.v.truth().velocity_m_s
    assert np.hypot(v[0], v[1]) == pytest.approx(2.0, abs=0.08)
    assert v[0] < 0 and v[1] > 0 and abs(v[0] + v[1]) < 0.1  # north-west, as asked
    assert f.v.get_param("MPC_XY_VEL_MAX") == 2.0


def test_local_ned_position_setpoint_flies_there():
    f = Flight().airborne()
    sp = OffboardSetpoint(SetpointFrame.LOCAL_NED, position_m=(3.0, -2.0, -4.0), yaw_rad=0.0)
    f.offboard(sp)
    f.fly(10.0, sp)
    np.testing.assert_allclose(f.v.telemetry().position_m, [3.0, -2.0, -4.0], atol=0.1)


def test_offboard_rejected_without_fresh_setpoints():
    f = Flight().airborne()
    reply = f.v.set_mode(f.t, FlightMode.OFFBOARD)
    assert reply.result == CommandResult.TEMPORARILY_REJECTED and "setpoint" in reply.reason
    f.v.offboard_setpoint(f.t, body_vel())
    f.fly(0.8)  # stale: older than offboard_fresh_s
    assert f.v.set_mode(f.t, FlightMode.OFFBOARD).result == CommandResult.TEMPORARILY_REJECTED
    f.v.offboard_setpoint(f.t, body_vel())
    assert f.v.set_mode(f.t, FlightMode.OFFBOARD).ok


@pytest.mark.parametrize("action_param, mode", [(None, FlightMode.HOLD), (4.0, FlightMode.LAND)])
def test_offboard_loss_failsafe(action_param, mode):
    f = Flight().airborne()
    if action_param is not None:
        assert f.v.set_param("COM_OBL_RC_ACT", action_param)
    f.offboard(body_vel())
    f.fly(2.0, body_vel(fwd=1.0))
    last_sp_t = f.t - DT
    f.fly(3.0)
    failsafe = f.kinds("failsafe")
    assert len(failsafe) == 1 and failsafe[0].detail["reason"] == "offboard_loss"
    delay = failsafe[0].time_s - last_sp_t
    assert CFG.autopilot.offboard_loss_timeout_s <= delay <= CFG.autopilot.offboard_loss_timeout_s + 0.05
    assert f.v.telemetry().mode == mode
    if mode == FlightMode.HOLD:
        assert np.linalg.norm(f.v.truth().velocity_m_s) < 0.1  # stopped and holding


def test_a_dead_app_offboard_loss_holds_then_the_data_link_loss_lands():
    """The app SIGKILLed mid-flight: its setpoints and heartbeats stop together. Offboard loss
    (COM_OF_LOSS_T) -> Hold, then data link loss (COM_DL_LOSS_T) -> Land, down and disarmed, alone."""
    f = Flight().airborne()
    f.v.heartbeat(f.t)
    f.offboard(body_vel())
    for _ in range(int(2.0 / 0.5)):  # the app alive: heartbeats at 2 Hz, setpoints every step
        last_beat_s = f.t
        f.v.heartbeat(f.t)
        f.fly(0.5, body_vel(fwd=0.5))
    f.fly(CFG.autopilot.offboard_loss_timeout_s + 0.5)
    assert f.v.telemetry().mode == FlightMode.HOLD
    f.fly(CFG.autopilot.datalink_loss_timeout_s)
    reasons = [(e.detail["reason"], e.detail["action"]) for e in f.kinds("failsafe")]
    assert reasons == [("offboard_loss", "hold"), ("datalink_loss", "land")]
    dll = next(e for e in f.kinds("failsafe") if e.detail["reason"] == "datalink_loss")
    assert 0.0 <= dll.time_s - last_beat_s - CFG.autopilot.datalink_loss_timeout_s <= 0.05
    assert f.v.telemetry().mode == FlightMode.LAND
    f.fly(15.0)
    assert f.v.telemetry().landed_state == LandedState.ON_GROUND and not f.v.telemetry().armed


def test_no_data_link_failsafe_without_a_heartbeat_ever_heard():
    """In-process links (lockstep) send no heartbeats: the failsafe never arms there."""
    f = Flight().airborne()
    f.fly(CFG.autopilot.datalink_loss_timeout_s + 1.0)
    assert not f.kinds("failsafe") and f.v.telemetry().mode == FlightMode.HOLD


# --- return and battery --------------------------------------------------------------------


def test_return_to_launch_comes_home_and_lands():
    f = Flight().airborne()
    sp = OffboardSetpoint(SetpointFrame.LOCAL_NED, position_m=(6.0, 4.0, -3.0), yaw_rad=0.0)
    f.offboard(sp)
    f.fly(8.0, sp)
    assert f.v.return_to_launch(f.t).ok
    f.fly(3.0)
    assert -f.v.telemetry().position_m[2] >= CFG.autopilot.return_alt_m - 0.3  # climbed to RTL alt first
    f.fly(30.0, until=lambda f: not f.v.telemetry().armed)
    tel = f.v.telemetry()
    assert not tel.armed and tel.mode == FlightMode.RETURN
    assert np.hypot(*(tel.position_m[:2] - tel.home_position_m[:2])) < 0.5


def battery_cfg(initial_pct: float):
    return replace_from_dict(CFG, {"battery": {"initial_pct": initial_pct}})


def test_battery_low_returns_then_critical_lands():
    f = Flight(battery_cfg(16.0)).airborne()
    assert f.v.telemetry().battery_remaining_pct > 15.5
    assert f.v.set_param("BAT_LOW_THR", 0.155) and f.v.set_param("BAT_CRIT_THR", 0.152)
    f.fly(20.0, until=lambda f: f.kinds("failsafe"))
    assert [e.detail["level"] for e in f.kinds("battery")] == ["low"]
    assert f.kinds("failsafe")[0].detail == {"reason": "battery_low", "action": "return"}
    assert f.v.telemetry().mode == FlightMode.RETURN
    f.fly(20.0, until=lambda f: len(f.kinds("failsafe")) > 1)
    assert [e.detail["level"] for e in f.kinds("battery")] == ["low", "critical"]
    assert f.kinds("failsafe")[1].detail == {"reason": "battery_critical", "action": "land"}
    assert f.v.telemetry().mode == FlightMode.LAND
    assert f.v.telemetry().battery_remaining_pct == pytest.approx(15.2, abs=0.05)


def test_arming_denied_on_low_battery_and_in_land_mode():
    f = Flight(battery_cfg(10.0))
    f.fly(0.1)
    assert f.v.arm(f.t).result == CommandResult.DENIED
    g = Flight()
    g.v.land(g.t)
    reply = g.v.arm(g.t)
    assert reply.result == CommandResult.DENIED and "LAND" in reply.reason
    assert g.v.set_mode(g.t, FlightMode.HOLD).ok and g.v.arm(g.t).ok


def test_params_known_ranged_and_listed():
    f = Flight()
    names = f.v.param_names()
    for name in ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MPC_LAND_SPEED", "MPC_XY_VEL_MAX", "RTL_RETURN_ALT"):
        assert name in names
    assert f.v.get_param("COM_OF_LOSS_T") == CFG.autopilot.offboard_loss_timeout_s
    assert f.v.get_param("NO_SUCH_PARAM") is None and not f.v.set_param("NO_SUCH_PARAM", 1.0)
    assert not f.v.set_param("MPC_LAND_SPEED", -1.0) and not f.v.set_param("COM_OBL_RC_ACT", 3.5)
    assert f.v.get_param("MPC_LAND_SPEED") == CFG.autopilot.land_speed_m_s
    assert f.v.set_param("RTL_RETURN_ALT", 12.0) and f.v.get_param("RTL_RETURN_ALT") == 12.0


def test_unsupported_mode_is_refused_without_change():
    f = Flight()
    assert f.v.set_mode(f.t, FlightMode.MISSION).result == CommandResult.UNSUPPORTED
    assert f.v.telemetry().mode == FlightMode.POSCTL


def test_telemetry_reports_odometry_not_truth():
    cfg = replace_from_dict(CFG, {"odometry": {"position_drift_m_per_sqrt_s": 0.2}})
    f = Flight(cfg).airborne()
    f.fly(10.0)
    tel, truth = f.v.telemetry(), f.v.truth()
    local_truth = truth.position_m - f.v.odometry.origin_m
    assert np.linalg.norm(tel.position_m - local_truth) > 0.05
    assert dataclasses.is_dataclass(tel) and tel.battery_remaining_pct < 100.0


def test_offboard_from_the_ground_takes_off_and_forced_disarm_falls():
    f = Flight()
    f.v.offboard_setpoint(f.t, body_vel())
    assert f.v.set_mode(f.t, FlightMode.OFFBOARD).ok and f.v.arm(f.t).ok
    f.fly(1.0, body_vel())
    assert f.v.telemetry().landed_state == LandedState.ON_GROUND  # zero velocity: stays down
    f.fly(3.0, body_vel(down=-1.0))
    assert f.v.telemetry().landed_state == LandedState.IN_AIR and f.v.truth().position_m[2] < -2.5
    assert f.v.disarm(f.t, force=True).ok
    f.fly(3.0)
    assert f.v.telemetry().landed_state == LandedState.ON_GROUND and len(f.kinds("landed")) == 1
    assert not f.kinds("failsafe")  # setpoints stopped while disarmed: no failsafe, just Hold
    assert f.v.telemetry().mode == FlightMode.HOLD
