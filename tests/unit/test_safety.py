"""Hull distance and the safety filter: limits hold in closed loop, and every intervention says why."""

from __future__ import annotations

import numpy as np
import pytest

from config.loader import ConfigError, from_dict
from control.hull import ConvexHullDistance
from control.safety import Limit, SafetyConfig, SafetyFilter
from control.types import PoseNed, VelocityBodyFrd

HALF_M = np.array([2.3, 0.95, 0.75])  # a car-sized box centred 0.75 m above the ground at (5, -3)
CENTER_M = np.array([5.0, -3.0, -0.75])
BOX = CENTER_M + HALF_M * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
DT_S = 0.05


def box_sdf(p):
    """Exact signed distance to the box (the reference)."""
    q = np.abs(np.atleast_2d(p) - CENTER_M) - HALF_M
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_hull_distance_is_exact_inside_outside_and_at_corners():
    rng = np.random.default_rng(0)
    hull = ConvexHullDistance(np.vstack([BOX, CENTER_M + rng.uniform(-1, 1, (30, 3)) * HALF_M]))
    p = CENTER_M + rng.uniform(-3, 3, (500, 3)) * HALF_M
    d, n = hull.query(p)
    assert np.allclose(d, box_sdf(p), atol=1e-9)
    h = 1e-6  # the direction is the gradient of the distance
    for i in range(0, 500, 50):
        grad = [(box_sdf(p[i] + h * e) - box_sdf(p[i] - h * e))[0] / (2 * h) for e in np.eye(3)]
        assert np.allclose(n[i], grad, atol=1e-4)
    assert hull.signed_distance_m(CENTER_M) == pytest.approx(-HALF_M.min())


@pytest.mark.parametrize("car_name", ["template", "van_a", "pickup_b"])
def test_hull_distance_agrees_with_the_simulators_car_hull(car_name):
    from sitl.cars.car import build_car, load_car  # test data only; control never imports sitl

    car = build_car(load_car(car_name))
    hull = ConvexHullDistance(car.hull_points_car_m)
    p = np.random.default_rng(1).uniform([-5, -3, -3], [5, 3, 0.5], (400, 3))
    assert np.allclose(hull.signed_distance_m(p), car.distance_to_hull_m(p), atol=1e-6)


def test_hull_rejects_degenerate_points():
    with pytest.raises(ValueError, match="degenerate"):
        ConvexHullDistance(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]))
    with pytest.raises(ValueError, match="N >= 4"):
        ConvexHullDistance(np.zeros((3, 3)))


def _fly(filt, pose, cmd_of, steps, **kw):
    """Integrate filtered commands; returns (poses, all reasons)."""
    poses, reasons = [pose], []
    for _ in range(steps):
        cmd, why = filt.apply(cmd_of(pose), pose, **kw, dt_s=DT_S)
        reasons += why
        p = pose.position_m + cmd.to_ned(pose.yaw_rad) * DT_S
        pose = PoseNed(*p, pose.yaw_rad + cmd.yaw_rate_rad_s * DT_S)
        poses.append(pose)
    return poses, reasons


@pytest.mark.parametrize("seed", range(6))
def test_clearance_never_violated_approaching_a_box_hull(seed):
    rng = np.random.default_rng(seed)
    cfg = SafetyConfig(max_speed_m_s=1.5, min_clearance_m=1.0)
    filt, hull = SafetyFilter(cfg), ConvexHullDistance(BOX)
    az = rng.uniform(-np.pi, np.pi)  # start 7 m out at a random bearing, aim at a random point of the car
    start = CENTER_M + np.array([7 * np.cos(az), 7 * np.sin(az), -rng.uniform(0.0, 1.5)])
    target = CENTER_M + rng.uniform(-1, 1, 3) * HALF_M
    yaw = float(np.arctan2(*(target - start)[[1, 0]]))

    def straight_at_it(pose):  # a controller that wants to fly through the car at full speed
        return VelocityBodyFrd.from_ned(2.0 * (target - pose.position_m) / np.linalg.norm(target - pose.position_m),
                                        pose.yaw_rad, 0.1)

    poses, reasons = _fly(filt, PoseNed(*start, yaw), straight_at_it, 300, hull_world_m=hull,
                          fence_center_ned_m=CENTER_M, home_down_m=0.0)
    d = box_sdf(np.array([p.position_m for p in poses]))
    assert d.min() >= cfg.min_clearance_m - 1e-9
    assert d.min() < cfg.min_clearance_m + 0.1  # it did get close: the filter let it approach
    assert any(r.limit is Limit.CLEARANCE for r in reasons) and any(r.limit is Limit.SPEED for r in reasons)


def test_inside_the_clearance_the_filter_pushes_out():
    cfg = SafetyConfig(min_clearance_m=1.0, push_out_m_s=0.2)
    pose = PoseNed(CENTER_M[0] + HALF_M[0] + 0.5, CENTER_M[1], -1.0, np.pi)  # 0.5 m off the front, facing it
    cmd, reasons = SafetyFilter(cfg).apply(VelocityBodyFrd(0.5, 0.3, 0, 0), pose, BOX, DT_S)
    v = cmd.to_ned(pose.yaw_rad)
    assert v[0] == pytest.approx(0.2) and v[1] == pytest.approx(-0.3)  # approach removed, sideways kept
    assert any("past the limit by 0.50 m" in str(r) for r in reasons)


def _pushed(cfg, steps=200, push_m_s2=1.2, kp=1.8, ki=0.4):
    """A drone whose velocity loop (PI, PX4's default gains) follows the filtered command while a steady
    force pushes it at the box's front at ``push_m_s2`` (a 3.4 m/s gust on the simulated drone); it
    hovers there, 1.05 m out, facing the box. Returns the closest distance to the box and the reasons."""
    filt, hull = SafetyFilter(cfg), ConvexHullDistance(BOX)
    p = np.array([CENTER_M[0] + HALF_M[0] + 1.05, CENTER_M[1], -1.0])
    v, integral, closest, reasons = np.zeros(3), np.zeros(3), np.inf, []
    for _ in range(steps):
        pose = PoseNed(*p, np.pi)
        cmd, why = filt.apply(VelocityBodyFrd.zero(), pose, hull, DT_S, fence_center_ned_m=CENTER_M,
                              velocity_ned_m_s=v)
        reasons += why
        error = cmd.to_ned(np.pi) - v
        integral = integral + ki * error * DT_S
        v = v + (kp * error + integral + np.array([-push_m_s2, 0.0, 0.0])) * DT_S
        p = p + v * DT_S
        closest = min(closest, float(box_sdf(p)[0]))
    return closest, reasons


def test_the_brake_holds_a_drone_a_gust_pushes_at_the_car():
    """The cap limits the command, not the drone: a steady push toward the car (a gust) carries it through
    the clearance unless the filter brakes on the measured approach."""
    cfg = SafetyConfig(min_clearance_m=0.5, brake_gain=0.0)
    no_brake, _ = _pushed(cfg)
    braked, reasons = _pushed(SafetyConfig(min_clearance_m=0.5))
    assert no_brake < 0.0  # into the car: only the push-out and the velocity loop resist
    assert braked > 0.3  # 0.17 m past the limit at worst, then the loop's integrator takes the push up
    assert any("braking by" in str(r) for r in reasons)


def test_the_brake_leaves_a_command_alone_while_the_drone_moves_within_the_cap():
    cfg = SafetyConfig(min_clearance_m=0.5)
    pose = PoseNed(CENTER_M[0] + HALF_M[0] + 1.0, CENTER_M[1], -1.0, np.pi)  # 0.5 m before the limit
    filt, cmd = SafetyFilter(cfg), VelocityBodyFrd(0.3, 0.1, 0.0, 0.0)
    alone = filt.apply(cmd, pose, BOX, DT_S)
    within = filt.apply(cmd, pose, BOX, DT_S, velocity_ned_m_s=(-0.4, 0.1, 0.0))  # 0.4 m/s toward it: allowed 0.5
    assert within == alone and within[1] == []
    unknown = filt.apply(cmd, pose, BOX, DT_S, velocity_ned_m_s=(np.nan, 0.0, 0.0))
    assert unknown == alone
    fast = filt.apply(cmd, pose, BOX, DT_S, velocity_ned_m_s=(-0.8, 0.0, 0.0))  # 0.3 m/s over the cap
    v = fast[0].to_ned(pose.yaw_rad)
    assert v[0] == pytest.approx(-(0.5 - 3.0 * 0.3))  # allowed - gain x excess: away from the car
    assert "braking by 0.90 m/s" in str(fast[1][0])


@pytest.mark.parametrize("box", [None, (-10.0, 10.0, -4.0, 6.0)])
def test_geofence_holds(box):
    cfg = SafetyConfig(geofence_radius_m=8.0, geofence_box_ned_m=box)
    center = np.array([0.0, 0.0, -2.0])
    poses, reasons = _fly(SafetyFilter(cfg), PoseNed(1.0, 1.0, -2.0, 0.4),
                          lambda p: VelocityBodyFrd(1.0, 0.4, 0.0, 0.0), 400, fence_center_ned_m=center)
    P = np.array([p.position_m for p in poses])
    if box is None:
        assert np.linalg.norm(P[:, :2], axis=1).max() <= 8.0 + 1e-9
        assert np.linalg.norm(P[-1, :2]) > 7.5
    else:
        assert P[:, 0].max() <= 10.0 and P[:, 1].max() <= 6.0 and P[:, 1].min() >= -4.0
    assert any(r.limit is Limit.GEOFENCE for r in reasons)


@pytest.mark.parametrize("down_m_s, limit", [(1.0, "altitude_min"), (-1.0, "altitude_max")])
def test_altitude_band_holds(down_m_s, limit):
    cfg = SafetyConfig(min_height_m=0.5, max_height_m=6.0)
    home_down = 0.3  # home is 0.3 m below the local origin
    poses, reasons = _fly(SafetyFilter(cfg), PoseNed(0, 0, -2.0, 0.0),
                          lambda p: VelocityBodyFrd(0.0, 0.0, down_m_s, 0.0), 300, home_down_m=home_down)
    heights = np.array([home_down - p.down_m for p in poses])
    assert heights.min() >= 0.5 - 1e-9 and heights.max() <= 6.0 + 1e-9
    assert any(r.limit.value == limit for r in reasons)


def test_the_floor_follows_a_rangefinder_height_and_odometry_without_one():
    cfg = SafetyConfig(min_height_m=0.5, max_height_m=6.0)
    filt, down = SafetyFilter(cfg), VelocityBodyFrd(0.0, 0.0, 0.5, 0.0)
    # odometry says 0.6 m above home, but it drifted: the rangefinder measures 0.3 m -> climb
    cmd, reasons = filt.apply(down, PoseNed(0, 0, -0.6, 0), None, DT_S, height_m=0.3)
    assert cmd.down_m_s == pytest.approx(-0.2) and str(reasons[0]).startswith("altitude_min: height 0.30 m (rangefinder)")
    # odometry says 0.4 m (below the floor), the rangefinder 1.5 m: the descent goes on
    cmd, reasons = filt.apply(down, PoseNed(0, 0, -0.4, 0), None, DT_S, height_m=1.5)
    assert cmd.down_m_s == pytest.approx(0.5) and not reasons
    for none in (None, float("nan")):  # no reading: odometry's height, as before
        cmd, reasons = filt.apply(down, PoseNed(0, 0, -0.4, 0), None, DT_S, height_m=none)
        assert cmd.down_m_s < 0 and str(reasons[0]).startswith("altitude_min: height 0.40 m (min")


def test_a_forward_range_stops_the_approach_the_hull_estimate_allows():
    cfg = SafetyConfig(min_clearance_m=0.25, drone_radius_m=0.3, min_range_clearance_m=0.1, slow_zone_m=1.0)
    filt, yaw = SafetyFilter(cfg), np.radians(30.0)
    pose = PoseNed(0.0, 0.0, -1.0, yaw)  # facing 30 deg east of north, nothing in the hull estimate
    ahead = VelocityBodyFrd(0.5, 0.2, 0.0, 0.0)
    cmd, reasons = filt.apply(ahead, pose, None, DT_S, range_ahead_m=0.9)  # 0.5 m beyond the 0.4 m limit
    assert cmd.forward_m_s == pytest.approx(0.5) and not reasons  # the slow zone allows 0.5 m/s there
    cmd, reasons = filt.apply(ahead, pose, None, DT_S, range_ahead_m=0.6)
    assert cmd.forward_m_s == pytest.approx(0.2) and cmd.right_m_s == pytest.approx(0.2)  # only forward is capped
    assert [str(r) for r in reasons] == ["range_ahead: 0.30 m ahead (rangefinder; min 0.10 m): speed toward it 0.50 m/s capped at 0.20 m/s"]
    # past it: the approach goes and the drone backs off, sideways motion kept
    cmd, reasons = filt.apply(ahead, pose, None, DT_S, range_ahead_m=0.35)
    assert cmd.forward_m_s == pytest.approx(-cfg.push_out_m_s) and cmd.right_m_s == pytest.approx(0.2)
    assert str(reasons[0]).startswith("range_ahead: 0.05 m ahead") and "pushing out" in str(reasons[0])
    # backing away and no reading (None, NaN: out of range or no sensor) are left alone
    away = VelocityBodyFrd(-0.3, 0.0, 0.0, 0.0)
    for cmd_in, r in ((away, 0.5), (ahead, None), (ahead, float("nan"))):
        cmd, reasons = filt.apply(cmd_in, pose, None, DT_S, range_ahead_m=r)
        assert np.allclose(cmd.as_array(), cmd_in.as_array()) and not reasons


def test_range_height_is_the_range_above_the_disarmed_reading_at_home():
    from control.range_height import RangeHeight

    rh = RangeHeight()
    assert rh.update(float("nan"), at_rest=True) is None  # nothing yet
    assert rh.update(1.0, at_rest=False) is None  # armed before any reading at home: no reference
    rh = RangeHeight()
    assert rh.update(0.31, at_rest=True) == pytest.approx(0.0)
    assert rh.update(0.29, at_rest=True) == pytest.approx(-0.01)  # the rest is the mean at home: 0.30
    assert rh.update(0.52, at_rest=False) == pytest.approx(0.22)  # armed, lifting off: no longer the rest
    assert rh.update(2.30, at_rest=False) == pytest.approx(2.0)
    assert rh.update(float("nan"), at_rest=False) is None  # out of range
    assert rh.update(0.80, at_rest=True) == pytest.approx(0.5)  # landed and disarmed elsewhere (a roof)
    assert rh.rest_m == pytest.approx(0.30)


def test_below_the_band_it_climbs_and_says_so():
    cmd, reasons = SafetyFilter(SafetyConfig()).apply(VelocityBodyFrd(0, 0, 0.5, 0), PoseNed(0, 0, -0.2, 0), None, DT_S)
    assert cmd.down_m_s == pytest.approx(-0.2) and any(r.limit is Limit.ALTITUDE_MIN for r in reasons)


def test_speed_and_yaw_limits_keep_direction_and_a_safe_command_passes_untouched():
    filt = SafetyFilter(SafetyConfig(max_speed_m_s=1.0, max_yaw_rate_deg_s=30.0))
    pose = PoseNed(0, 0, -3.0, 0.0)
    cmd, reasons = filt.apply(VelocityBodyFrd(2.0, 0.0, 0.0, 0.2), pose, None, DT_S)
    assert cmd.forward_m_s == pytest.approx(1.0) and cmd.yaw_rate_rad_s == pytest.approx(0.1)
    assert len(reasons) == 1 and reasons[0].limit is Limit.SPEED
    cmd, reasons = filt.apply(VelocityBodyFrd(0.3, -0.2, 0.1, 0.05), pose, None, DT_S)
    assert reasons == [] and cmd == VelocityBodyFrd(0.3, -0.2, 0.1, 0.05)
    cmd, reasons = filt.apply(VelocityBodyFrd(float("nan"), 0, 0, 0), pose, None, DT_S)
    assert cmd == VelocityBodyFrd.zero() and reasons[0].limit is Limit.INVALID_COMMAND


def test_bad_config_names_file_and_key():
    box = from_dict(SafetyConfig, {"geofence_box_ned_m": [-5, 5, -4, 4]}, source="safety.yaml")
    assert box.geofence_box_ned_m == (-5.0, 5.0, -4.0, 4.0)
    with pytest.raises(ConfigError, match=r"safety.yaml: max_speed_m_s"):
        from_dict(SafetyConfig, {"max_speed_m_s": -1.0}, source="safety.yaml")
    with pytest.raises(ValueError, match="max_height_m"):
        SafetyConfig(min_height_m=5.0, max_height_m=2.0)
    with pytest.raises(ValueError, match="geofence_box_ned_m"):
        SafetyConfig(geofence_box_ned_m=(1.0, 0.0, 0.0, 1.0))
