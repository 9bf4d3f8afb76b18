"""SimWorld in lockstep: the car scene, the drone, the camera and the events, with no clock."""

import numpy as np
import pytest

from config import load_sim_config, replace_from_dict
from sitl.types import FlightMode, OffboardSetpoint, SetpointFrame
from sitl.world import SimWorld


@pytest.fixture(scope="module")
def cfg():
    return replace_from_dict(load_sim_config(), {"camera": {"width_px": 160, "height_px": 120, "fx_px": 80.0,
                                                            "fy_px": 80.0, "cx_px": 80.0, "cy_px": 60.0}})


def fly_to_hover(world, seconds=8.0):
    port = world.port
    assert port.arm(world.time_s).ok
    assert port.takeoff(world.time_s).ok
    world.advance_to(world.time_s + seconds)


def test_takeoff_hover_and_camera_frames_with_latency(cfg):
    world = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=1)
    fly_to_hover(world)
    truth = world.vehicle.truth()
    assert abs(-truth.position_m[2] - cfg.autopilot.takeoff_alt_m) < 0.3
    assert world.port.telemetry().mode == FlightMode.HOLD
    frames = world.poll_frames()
    # 30 Hz for 8 s, less the frames still inside their latency window
    assert abs(len(frames) - 8.0 * cfg.camera.rate_hz) <= 3
    assert all(b.stamp_s > a.stamp_s for a, b in zip(frames, frames[1:]))
    assert all(f.stamp_s + cfg.camera.latency_s <= world.time_s + 1e-9 for f in frames)
    assert frames[-1].rgb.shape == (120, 160, 3)
    # the car is ahead of the drone: it fills part of the image with non-sky, non-ground labels
    labels = world.render(what=("labels",)).labels
    assert (labels > 0).mean() > 0.02
    kinds = [e.kind for e in world.pop_events()]
    assert "armed" in kinds or "mode" in kinds


def test_flying_into_the_car_is_a_collision_event(cfg):
    world = SimWorld(cfg, "sedan", (-5.0, 0.0, 0.0), seed=2)
    port = world.port
    fly_to_hover(world, 6.0)
    world.pop_events()
    # descend to bumper height then fly forward (north) into the car's rear
    forward = OffboardSetpoint(SetpointFrame.LOCAL_NED, velocity_m_s=(1.5, 0.0, 0.5), yaw_rate_rad_s=0.0)
    port.offboard_setpoint(world.time_s, forward)
    assert port.set_mode(world.time_s, FlightMode.OFFBOARD).ok
    for _ in range(int(8.0 / cfg.world.control_dt_s)):
        port.offboard_setpoint(world.time_s, forward)
        world.step()
        if world.collision_count:
            break
    assert world.collision_count >= 1
    hits = [e for e in world.pop_events() if e.kind == "collision"]
    assert hits and hits[0].detail["geom"]
    assert world.clearance_m() < 0.2


def test_start_inside_or_touching_the_car_is_refused(cfg):
    with pytest.raises(ValueError, match="inside the car"):
        SimWorld(cfg, "sedan", (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="too close"):
        SimWorld(cfg, "sedan", (-2.6, 0.0, 0.0))


def test_same_seed_same_flight(cfg):
    def run(seed):
        world = SimWorld(cfg, "suv_a", (-7.0, 2.0, 0.3), seed=seed, render=False)
        fly_to_hover(world, 4.0)
        return world.port.telemetry().position_m
    assert np.array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))  # odometry noise differs with the seed


def test_falling_onto_the_ground_is_a_collision_but_landing_is_not(cfg):
    world = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=3, render=False)
    fly_to_hover(world, 6.0)
    assert world.port.land(world.time_s).ok
    world.advance_to(world.time_s + 8.0)
    assert world.collision_count == 0 and not world.port.telemetry().armed
    world = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=3, render=False)
    fly_to_hover(world, 6.0)
    assert world.port.disarm(world.time_s, force=True).ok  # motors off at 2.5 m: it falls
    world.advance_to(world.time_s + 2.0)
    hits = [e for e in world.pop_events() if e.kind == "collision"]
    assert [h.detail["geom"] for h in hits] == ["ground"] and hits[0].detail["speed_m_s"] > 3.0


def test_the_rangefinder_reads_the_ground_and_the_car_roof_below_with_noise(cfg):
    from dataclasses import replace as dc_replace

    world = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=1)
    rf, state = world.vehicle.rangefinder, world.vehicle.truth()
    assert world.port.telemetry().range_down_m == pytest.approx(cfg.drone.radius_m, abs=0.05)
    assert world.port.telemetry().range_limits_m == (cfg.rangefinder.min_m, cfg.rangefinder.max_m)
    above_ground = dc_replace(state, position_m=np.array([-7.0, 0.0, -2.0]))
    assert rf.true_range_m(above_ground) == pytest.approx(2.0, abs=1e-6)
    roof = rf.true_range_m(dc_replace(state, position_m=np.array([0.0, 0.0, -3.0])))
    assert 1.0 < roof < 2.0  # the car's roof, 1-2 m high
    readings = np.array([rf.read(above_ground) for _ in range(200)])
    assert readings.std() == pytest.approx(cfg.rangefinder.noise_m, rel=0.3)
    assert np.isnan(rf.read(dc_replace(state, position_m=np.array([-7.0, 0.0, -20.0]))))  # beyond max_m
    fly_to_hover(world)
    t = world.port.telemetry()
    assert t.range_down_m == pytest.approx(-world.vehicle.truth().position_m[2], abs=0.06)


def test_the_rangefinder_leaves_the_odometry_noise_as_it_was(cfg):
    from config import replace_from_dict as rfd

    off = rfd(cfg, {"rangefinder": {"enabled": False}})
    a, b = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=4), SimWorld(off, "sedan", (-7.0, 0.0, 0.0), seed=4)
    for w in (a, b):
        fly_to_hover(w, 3.0)
    assert np.array_equal(a.port.telemetry().position_m, b.port.telemetry().position_m)
    assert np.isnan(b.port.telemetry().range_down_m) and b.port.telemetry().range_limits_m is None
