"""Odometry drift and noise statistics, seeding, and the battery's drain and voltage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from config import BatteryConfig, OdometryConfig
from control.geometry import euler_to_R, yaw_of
from sitl.physics.battery import Battery, cell_open_circuit_v
from sitl.physics.odometry import Odometry
from sitl.types import VehicleState

DRIFT_ONLY = OdometryConfig(position_noise_m=0.0, velocity_noise_m_s=0.0, yaw_noise_deg=0.0,
                            position_drift_m_per_sqrt_s=0.05, yaw_drift_deg_per_sqrt_s=0.5)


def still(position=(1.0, 2.0, -0.3), yaw_rad=0.4, velocity=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(np.array(position, float), np.array(velocity, float), euler_to_R(0.05, -0.02, yaw_rad),
                        np.zeros(3))


def drift_at(cfg: OdometryConfig, seed: int, times_s, dt_s: float = 0.05):
    """(position error, yaw error) of a still vehicle at each of ``times_s``."""
    odo, truth = Odometry(cfg, np.random.default_rng(seed)), still()
    out, t, k = [], 0.0, 0
    wanted = list(times_s)
    while wanted:
        est = odo.update(t, truth)
        if t + 1e-9 >= wanted[0]:
            yaw_err = math.remainder(est.yaw_rad - yaw_of(truth.R_world_body), 2 * math.pi)
            out.append((est.position_m - (truth.position_m - odo.origin_m), yaw_err))
            wanted.pop(0)
        k += 1
        t = k * dt_s
    return out


def test_drift_grows_like_sqrt_t_over_many_seeds():
    times = (2.5, 10.0)
    runs = [drift_at(DRIFT_ONLY, seed, times) for seed in range(300)]
    for i, t in enumerate(times):
        pos = np.array([r[i][0] for r in runs])
        yaw = np.array([r[i][1] for r in runs])
        expected = DRIFT_ONLY.position_drift_m_per_sqrt_s * math.sqrt(t)
        assert np.std(pos) == pytest.approx(expected, rel=0.12)  # 900 samples: ~2.4 % std error
        assert abs(np.mean(pos)) < 3 * expected / math.sqrt(900)
        assert np.std(yaw) == pytest.approx(math.radians(DRIFT_ONLY.yaw_drift_deg_per_sqrt_s) * math.sqrt(t), rel=0.15)
    var_ratio = np.var([r[1][0] for r in runs]) / np.var([r[0][0] for r in runs])
    assert var_ratio == pytest.approx(10.0 / 2.5, rel=0.2)  # variance linear in time: std ~ sqrt(t)


def test_seeded_odometry_is_reproducible_and_seeds_differ():
    cfg = OdometryConfig()
    a, b, c = (drift_at(cfg, s, (1.0, 3.0)) for s in (7, 7, 8))
    for (pa, ya), (pb, yb) in zip(a, b):
        np.testing.assert_array_equal(pa, pb)
        assert ya == yb
    assert not np.allclose(a[1][0], c[1][0])


def test_origin_is_the_first_pose_and_noise_has_configured_spread():
    cfg = OdometryConfig(position_drift_m_per_sqrt_s=0.0, yaw_drift_deg_per_sqrt_s=0.0)
    odo = Odometry(cfg, np.random.default_rng(0))
    first = odo.update(0.0, still())
    assert np.linalg.norm(first.position_m) < 5 * cfg.position_noise_m  # home = EKF origin
    moved = still(position=(4.0, 2.0, -3.3), velocity=(1.0, 0.0, 0.0))
    samples = [odo.update(0.01 * (i + 1), moved) for i in range(2000)]
    p = np.array([s.position_m for s in samples])
    np.testing.assert_allclose(p.mean(0), [3.0, 0.0, -3.0], atol=0.003)
    assert p.std(0) == pytest.approx([cfg.position_noise_m] * 3, rel=0.1)
    v = np.array([s.velocity_m_s for s in samples])
    assert v.std(0) == pytest.approx([cfg.velocity_noise_m_s] * 3, rel=0.1)
    # roll and pitch stay true; only yaw carries the error
    R_true, R_est = moved.R_world_body, samples[-1].R_world_body
    assert R_est[2] == pytest.approx(R_true[2], abs=1e-12)


def test_odometry_rejects_time_going_backwards():
    odo = Odometry(OdometryConfig(), np.random.default_rng(0))
    odo.update(1.0, still())
    with pytest.raises(ValueError, match="backwards"):
        odo.update(0.5, still())


# --- battery -------------------------------------------------------------------------------


def test_hover_endurance_matches_config():
    cfg = BatteryConfig()
    bat = Battery(cfg)
    for _ in range(900):
        bat.update(cfg.hover_endurance_s / 900, load=1.0)
    assert bat.remaining_pct == pytest.approx(0.0, abs=1e-6)
    bat = Battery(cfg)
    bat.update(90.0, load=1.0)
    assert bat.remaining_pct == pytest.approx(90.0, rel=1e-9)


def test_more_thrust_draws_more_current_and_sags_voltage():
    cfg = BatteryConfig()
    hover, climb, off = Battery(cfg), Battery(cfg), Battery(cfg)
    s_h, s_c, s_o = hover.update(1.0, 1.0), climb.update(1.0, 1.6), off.update(1.0, 0.0)
    assert s_o.current_a == pytest.approx(cfg.avionics_current_a)
    assert s_o.current_a < s_h.current_a < s_c.current_a
    assert s_c.current_a == pytest.approx(cfg.avionics_current_a + (s_h.current_a - cfg.avionics_current_a) * 1.6 ** 1.5)
    assert s_c.voltage_v < s_h.voltage_v < s_o.voltage_v
    assert s_c.consumed_mah > s_h.consumed_mah > s_o.consumed_mah > 0


def test_voltage_falls_with_charge_between_empty_and_full():
    cfg = BatteryConfig()
    socs = np.linspace(0, 1, 21)
    v = [cell_open_circuit_v(cfg, s) for s in socs]
    assert v[0] == pytest.approx(cfg.empty_cell_v) and v[-1] == pytest.approx(cfg.full_cell_v)
    assert np.all(np.diff(v) > 0)
    bat = Battery(BatteryConfig(initial_pct=50.0, internal_resistance_ohm=0.0))
    assert bat.voltage_v == pytest.approx(cfg.cells * cell_open_circuit_v(cfg, 0.5))


def test_battery_drains_in_flight():
    from sitl.physics.vehicle import standalone_vehicle

    v = standalone_vehicle(seed=3)
    assert v.arm(0.0).ok and v.takeoff(0.0).ok
    t = 0.0
    while t < 5.0:
        v.step(t)
        t += v.control_dt_s
    tel = v.telemetry()
    assert 99.0 < tel.battery_remaining_pct < 100.0 - 4.0 / 9.0  # >= 4 s near hover at 9 s per %
    assert tel.battery_current_a > 15.0
    assert tel.battery_voltage_v < BatteryConfig().cells * BatteryConfig().full_cell_v
