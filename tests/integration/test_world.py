"""SimWorld in lockstep: the car scene, the drone, the camera and the events, with no clock."""

import numpy as np
import pytest

from config import load_sim_config, replace_from_dict
from sitl.types import FlightMode, OffboardSetpoint, SetpointFrame
from sitl.physics.world import SimWorld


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


def test_a_lazy_frame_renders_on_first_read_the_image_an_eager_one_had(cfg):
    """Lockstep worlds render a frame's pixels only when something reads them (sitl.physics.world.CameraFrame):
    the same image, rendered later, since the camera sees nothing that moves but itself."""
    eager, lazy = (SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=1, lazy_frames=lz) for lz in (False, True))
    for w in (eager, lazy):
        fly_to_hover(w, 3.0)
    a, b = eager.poll_frames(), lazy.poll_frames()
    assert [f.index for f in a] == [f.index for f in b] and lazy.render_time_s == 0.0
    assert all(not f.rendered for f in b) and b[5].shape == (120, 160, 3)
    lazy.advance_to(lazy.time_s + 2.0)  # the drone has moved on since those frames were taken
    for i in (5, len(b) - 1):
        assert np.array_equal(a[i].rgb, b[i].rgb) and b[i].rendered
    assert not b[6].rendered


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


def test_the_forward_ranger_sees_the_car_ahead_in_its_cone_and_not_behind(cfg):
    from dataclasses import replace as dc_replace

    from sitl.physics.rangefinder import FORWARD_BODY, Rangefinder, cone_directions

    world = SimWorld(cfg, "sedan", (-7.0, 0.0, 0.0), seed=1)
    rf, state = world.vehicle.rangefinder_forward, world.vehicle.truth()
    assert len(rf.directions_body) == 29  # a 7 x 7 grid over the cone's square, the 29 inside the cone
    # on the ground the cone's lowest ray (half its 45 deg down) meets the ground
    assert world.port.telemetry().range_forward_m == pytest.approx(0.3 / np.sin(np.radians(22.5)), abs=0.05)
    assert world.port.telemetry().range_forward_limits_m == (cfg.rangefinder_forward.min_m, cfg.rangefinder_forward.max_m)
    at = dc_replace(state, position_m=np.array([-3.0, 0.0, -0.8]))  # bumper height, the car ahead (north)
    assert 0.5 < rf.true_range_m(at) < 1.0  # the sedan's rear, ~0.7 m ahead
    # 1.8 m up the beam passes over the car, the cone's lower rays meet its rear window
    beam = Rangefinder(cfg.rangefinder_forward, world.model, world.data, world.vehicle.body.body_id,
                       np.random.default_rng(0), cone_directions(FORWARD_BODY))
    high = dc_replace(at, position_m=np.array([-3.0, 0.0, -1.8]))
    assert 1.5 < rf.true_range_m(high) < 2.5 and beam.true_range_m(high) > 4.0
    # facing away (yaw 180 deg): nothing within its 4 m
    assert np.isnan(rf.read(dc_replace(high, R_world_body=np.diag([-1.0, -1.0, 1.0]))))


def test_the_forward_range_stops_a_drone_the_hull_estimate_would_let_hit_the_car(cfg):
    """No hull estimate at all (as if the CNN's put the car a metre further): the range alone keeps the sphere
    off the car while the command flies straight at its rear at bumper height."""
    from app.links.link_sim import setpoint_of, vehicle_telemetry
    from control.safety import SafetyConfig, SafetyFilter
    from control.types import VelocityBodyFrd

    world = SimWorld(cfg, "sedan", (-5.0, 0.0, 0.0), seed=2)
    port, dt_s = world.port, 0.05
    fly_to_hover(world, 6.0)
    safety = SafetyFilter(SafetyConfig(drone_radius_m=cfg.drone.radius_m, min_range_clearance_m=0.1, min_height_m=0.2))
    clearance, reasons_seen = np.inf, set()
    for i in range(int(16.0 / dt_s)):
        tel = port.telemetry()
        low = tel.position_m[2] > -0.4  # 0.4 m above home, 0.7 m up: the rear face is ahead, not below
        want = VelocityBodyFrd(0.5, 0.0, 0.0, 0.0) if low else VelocityBodyFrd(0.0, 0.0, 0.5, 0.0)
        cmd, reasons = safety.apply(want, vehicle_telemetry(tel).pose, None, dt_s, range_ahead_m=tel.range_forward_m)
        reasons_seen |= {r.limit.value for r in reasons}
        port.offboard_setpoint(world.time_s, setpoint_of(cmd))
        if i == 0:
            assert port.set_mode(world.time_s, FlightMode.OFFBOARD).ok
        world.advance_to(world.time_s + dt_s)
        clearance = min(clearance, world.clearance_m())
    assert world.collision_count == 0 and "range_ahead" in reasons_seen
    assert 0.03 < clearance and world.clearance_m() < 0.35  # near its 0.1 m, and it got there
    assert np.linalg.norm(world.vehicle.truth().velocity_m_s) < 0.1  # stopped, not pushed about
