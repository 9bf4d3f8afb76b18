"""The quadrotor body (MJCF, NED/FRD accessors, wrench, contacts) and the PX4-like cascade."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from config import DroneConfig
from control.geometry import R_to_euler, yaw_of
from sitl.autopilot.px4_control import G_M_S2, CascadeController, ControlTarget, thrust_direction
from sitl.physics.quadrotor import QuadrotorBody, collisions, minimal_world_mjcf

CFG = DroneConfig()
DT = 0.004  # control period; two physics steps of 0.002 s


def make_body(cfg: DroneConfig = CFG, boxes=()):
    model = mujoco.MjModel.from_xml_string(minimal_world_mjcf(cfg, 0.002, boxes))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, QuadrotorBody(model, data, cfg)


def fly(body, ctl, target_fn, seconds):
    """Close the loop on truth for ``seconds``; returns the list of states seen."""
    states = []
    for i in range(int(round(seconds / DT))):
        s = body.state()
        states.append(s)
        body.apply_wrench(*ctl.update(DT, s, target_fn(i * DT, s)))
        for _ in range(2):
            mujoco.mj_step(body.model, body.data)
    return states


# --- body --------------------------------------------------------------------------------


def test_rests_on_the_ground_heading_north():
    _, _, body = make_body()
    s = body.state()
    np.testing.assert_allclose(s.position_m, [0, 0, -CFG.radius_m], atol=1e-9)
    np.testing.assert_allclose(s.R_world_body, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 90.0, -135.0])
def test_set_pose_round_trip(yaw_deg):
    _, _, body = make_body()
    body.set_pose(np.array([1.5, -2.0, -3.0]), math.radians(yaw_deg))
    s = body.state()
    np.testing.assert_allclose(s.position_m, [1.5, -2.0, -3.0], atol=1e-9)
    assert yaw_of(s.R_world_body) == pytest.approx(math.radians(yaw_deg), abs=1e-9)
    assert np.all(s.velocity_m_s == 0) and np.all(s.angular_velocity_body_rad_s == 0)


def step_wrench(body, thrust, torque, seconds):
    for _ in range(int(round(seconds / 0.002))):
        body.apply_wrench(thrust, torque)
        mujoco.mj_step(body.model, body.data)
    return body.state()


def test_hover_thrust_balances_weight_and_more_climbs_in_ned():
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -3.0]), 0.0)
    s = step_wrench(body, CFG.mass_kg * 9.81, np.zeros(3), 1.0)
    assert abs(s.position_m[2] + 3.0) < 1e-3
    s = step_wrench(body, 1.5 * CFG.mass_kg * 9.81, np.zeros(3), 0.5)
    assert s.velocity_m_s[2] < -1.0  # NED: climbing is negative z


@pytest.mark.parametrize("axis, sign_check", [(0, "roll right"), (1, "pitch up"), (2, "yaw east")])
def test_frd_torques_turn_the_body_the_frd_way(axis, sign_check):
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -5.0]), 0.0)
    torque = np.zeros(3)
    torque[axis] = 0.01
    s = step_wrench(body, CFG.mass_kg * 9.81, torque, 0.2)
    rate = s.angular_velocity_body_rad_s
    assert rate[axis] > 0 and abs(rate[(axis + 1) % 3]) < 1e-6, sign_check
    angle = R_to_euler(s.R_world_body)[axis]  # roll, pitch, yaw
    assert angle > 0


def test_linear_drag_slows_the_body():
    _, data, body = make_body()
    body.set_pose(np.array([0, 0, -5.0]), 0.0)
    data.qvel[0] = 2.0  # ENU x = east
    s = step_wrench(body, CFG.mass_kg * 9.81, np.zeros(3), 1.0)
    expected = 2.0 * math.exp(-CFG.linear_drag_n_s_m / CFG.mass_kg * 1.0)
    assert s.velocity_m_s[1] == pytest.approx(expected, rel=0.02)  # NED y = east


def test_collision_with_a_box_is_reported_and_the_ground_is_not():
    model, data, body = make_body(boxes=(("crate", (3.0, 0.0, -0.5), (0.5, 0.5, 0.5)),))
    mujoco.mj_forward(model, data)
    assert collisions(model, data, body) == []
    assert "ground" in [c.other_geom for c in body.contacts()]
    body.set_pose(np.array([3.0 - 0.5 - CFG.radius_m + 0.05, 0.0, -0.5]), 0.0)
    assert collisions(model, data, body) == ["crate"]
    crate = [c for c in body.contacts() if c.other_geom == "crate"][0]
    assert crate.penetration_m == pytest.approx(0.05, abs=1e-6)


# --- cascade -----------------------------------------------------------------------------


def test_thrust_direction_respects_tilt_limit():
    body_z, limited = thrust_direction(np.array([30.0, 0.0, 0.0]), math.radians(35))
    assert limited and math.degrees(math.acos(body_z[2])) == pytest.approx(35.0)
    assert body_z[0] < 0  # accelerate north: thrust (-body_z) leans north
    body_z, limited = thrust_direction(np.zeros(3), math.radians(35))
    assert not limited and np.allclose(body_z, [0, 0, 1])


def test_hover_holds_position_and_altitude():
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -3.0]), 0.3)
    ctl = CascadeController(CFG)
    states = fly(body, ctl, lambda t, s: ControlTarget(position_m=(0, 0, -3.0), yaw_rad=0.3), 10.0)
    late = np.array([s.position_m for s in states[len(states) // 2:]])
    assert np.max(np.abs(late - [0, 0, -3.0])) < 0.01
    assert abs(yaw_of(states[-1].R_world_body) - 0.3) < 1e-3


@pytest.mark.parametrize("v_ned", [(1, 0, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
def test_velocity_step_settles_like_px4(v_ned):
    """Realism: a 1 m/s step reaches 0.8-1.0 m/s within ~1-2 s and settles at 1 m/s."""
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -10.0]), 0.0)
    ctl = CascadeController(CFG)
    fly(body, ctl, lambda t, s: ControlTarget(velocity_m_s=(0, 0, 0), yaw_rate_rad_s=0.0), 1.5)  # spin up
    states = fly(body, ctl, lambda t, s: ControlTarget(velocity_m_s=v_ned, yaw_rate_rad_s=0.0), 4.0)
    v = np.array([s.velocity_m_s for s in states])
    along = v @ np.asarray(v_ned, float)
    assert 0.8 <= along[int(2.0 / DT)] <= 1.05
    assert along[-1] == pytest.approx(1.0, abs=0.03)
    assert np.max(np.linalg.norm(v - along[:, None] * np.asarray(v_ned, float), axis=1)) < 0.05


def test_yaw_rate_setpoint_turns_like_px4():
    """Realism: 45 deg/s for 4 s turns ~170-180 deg (PX4 SITL measured ~170)."""
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -5.0]), 0.0)
    ctl = CascadeController(CFG)
    rate = math.radians(45)
    states = fly(body, ctl, lambda t, s: ControlTarget(velocity_m_s=(0, 0, 0), yaw_rate_rad_s=rate), 4.0)
    yaw = np.unwrap([yaw_of(s.R_world_body) for s in states])
    assert 165 <= math.degrees(yaw[-1] - yaw[0]) <= 182


def test_limits_speed_tilt_yaw_rate_and_motors():
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -20.0]), 0.0)
    ctl = CascadeController(CFG)
    thrusts = []

    def target(t, s):
        thrusts.append(ctl.motors_n.copy())
        return ControlTarget(velocity_m_s=(30.0, 10.0, -8.0), yaw_rate_rad_s=10.0)

    states = fly(body, ctl, target, 6.0)
    v = np.array([s.velocity_m_s for s in states])
    assert np.max(np.hypot(v[:, 0], v[:, 1])) <= CFG.max_speed_xy_m_s * 1.02
    assert np.max(-v[:, 2]) <= CFG.max_speed_up_m_s * 1.1
    tilt = [math.degrees(math.acos(np.clip(s.R_world_body[2, 2], -1, 1))) for s in states]
    assert max(tilt) <= CFG.max_tilt_deg + 3.0
    yaw_rate = [abs(s.angular_velocity_body_rad_s[2]) for s in states]
    assert max(yaw_rate) <= math.radians(CFG.max_yaw_rate_deg_s) * 1.05
    m = np.array(thrusts)
    assert m.min() >= 0.0 and m.max() <= ctl.motor_max_n + 1e-9


def test_speed_override_from_params_is_honoured():
    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -20.0]), 0.0)
    ctl = CascadeController(CFG)
    states = fly(body, ctl, lambda t, s: ControlTarget(velocity_m_s=(5.0, 0, 0), max_speed_xy_m_s=2.0), 4.0)
    assert states[-1].velocity_m_s[0] == pytest.approx(2.0, abs=0.05)


def test_motor_lag_delays_thrust():
    ctl = CascadeController(CFG)
    cmd = np.full(4, ctl.motor_max_n)
    thrust, _ = ctl.motors_to_wrench(CFG.motor_time_constant_s, cmd)
    assert thrust == pytest.approx(ctl.thrust_max_n * (1 - math.exp(-1)), rel=1e-6)
    assert ctl.thrust_max_n == pytest.approx(CFG.thrust_to_weight * CFG.mass_kg * G_M_S2)


def test_mixer_gives_up_yaw_before_roll_pitch():
    ctl = CascadeController(CFG)
    thrust = ctl.thrust_max_n * 0.5
    roll = np.array([0.5, 0.0, 0.0]) * ctl.torque_scale_nm
    f = ctl.mix(thrust, roll + np.array([0, 0, ctl.torque_scale_nm[2]]))
    w = ctl.B @ f
    assert w[1] == pytest.approx(roll[0], rel=1e-6)  # roll kept
    assert w[3] < ctl.torque_scale_nm[2]  # yaw reduced
    assert f.max() <= ctl.motor_max_n + 1e-9


# --- wind (sitl/physics/wind.py) -------------------------------------------------------------------


def _wind_fly(body, ctl, wind, seconds, target):
    states = []
    for _ in range(int(round(seconds / DT))):
        s = body.state()
        states.append(s)
        wind.step(DT)
        body.apply_wrench(*ctl.update(DT, s, target), wind.velocity_ned())
        for _ in range(2):
            mujoco.mj_step(body.model, body.data)
    return states


def test_a_steady_wind_pushes_the_drone_downwind_until_the_position_loop_takes_it_up():
    from config import WindConfig
    from sitl.physics.wind import Wind

    _, _, body = make_body()
    body.set_pose(np.array([0, 0, -3.0]), 0.0)
    ctl = CascadeController(CFG)
    hold = ControlTarget(position_m=(0, 0, -3.0), yaw_rad=0.0)
    fly(body, ctl, lambda t, s: hold, 2.0)  # settled in still air
    wind = Wind(WindConfig(speed_m_s=3.0, toward_deg=90.0))  # toward the east
    states = _wind_fly(body, ctl, wind, 12.0, hold)
    east = np.array([s.position_m[1] for s in states])
    assert east.max() > 0.05  # blown east: drag 0.35 N s/m x 3 m/s on 1.5 kg
    assert abs(east[-1]) < 0.5 * east.max()  # the integrator took the wind up again
    assert np.all(np.abs([s.position_m[0] for s in states]) < 0.05)  # nothing north-south


def test_gusts_are_stationary_seeded_and_still_air_draws_nothing():
    from config import WindConfig
    from sitl.physics.wind import Wind

    cfg = WindConfig(gust_std_m_s=1.0, gust_time_s=3.0)
    a, b = (Wind(cfg, np.random.default_rng(5)) for _ in range(2))
    samples = []
    for _ in range(40000):  # 160 s at 250 Hz
        a.step(DT)
        b.step(DT)
        samples.append(a.velocity_ned().copy())
    assert np.array_equal(a.velocity_ned(), b.velocity_ned())
    g = np.array(samples)
    assert np.all(g[:, 2] == 0) and 0.6 < g[:, :2].std() < 1.4
    still = Wind(WindConfig())
    still.step(DT)
    assert still.still and np.array_equal(still.velocity_ned(), np.zeros(3))
    with pytest.raises(ValueError, match="gusts .* need a generator"):
        Wind(cfg)
