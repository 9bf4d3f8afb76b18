"""A PX4-like multicopter cascade, as a pure, time-stepped object.

Structure and conventions follow PX4's ``mc_pos_control`` (PositionControl.cpp),
``mc_att_control`` (AttitudeControl.cpp) and ``mc_rate_control`` (RateControl.cpp):

    position P  ->  velocity PID  ->  acceleration  ->  thrust vector (tilt limit)
    -> attitude P (reduced attitude first, yaw weighted by MC_YAW_WEIGHT)
    -> body-rate PID  ->  normalised torques  ->  X-quad mixer with saturation
    -> first-order motor lag  ->  (collective thrust, body torques)

A setpoint axis is controlled in position where its position component is
finite, else in velocity (PX4's NaN convention); a velocity given together
with a position is a feed-forward. Everything is world NED / body FRD, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from config import DroneConfig
from control.geometry import R_to_quat, rot_z, yaw_of

from sitl.types import VehicleState

G_M_S2 = 9.80665
THRUST_MIN_FRACTION = 0.12  # MPC_THR_MIN: least collective thrust in flight, of the maximum
IDLE_THRUST_FRACTION = 0.05  # armed on the ground: motors spin at idle, of the maximum
RATE_INT_LIM = 0.3  # MC_RR_INT_LIM (normalised torque)


@dataclass(frozen=True)
class ControlTarget:
    """What the autopilot asks of the cascade for one control period (NED, SI).

    ``position_m`` / ``velocity_m_s`` are 3-tuples whose components may be NaN
    (axis not controlled at that level). ``yaw_rad`` None holds no heading and
    flies ``yaw_rate_rad_s`` (None = 0). ``max_speed_*`` override the config's
    limits (PX4 parameters changed at run time). ``idle``: armed on the ground,
    motors at idle, integrators reset.
    """

    position_m: tuple[float, float, float] | None = None
    velocity_m_s: tuple[float, float, float] | None = None
    acceleration_m_s2: tuple[float, float, float] | None = None  # feed-forward (a trajectory's)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    max_speed_xy_m_s: float | None = None
    max_speed_up_m_s: float | None = None
    max_speed_down_m_s: float | None = None
    idle: bool = False


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (numpy's cross costs ~25 us per call on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _nan3(v) -> np.ndarray:
    return np.full(3, np.nan) if v is None else np.asarray(v, dtype=float)


def slew(previous: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    """Move ``previous`` toward ``target`` by at most ``max_step`` (Euclidean)."""
    d = target - previous
    n = float(np.linalg.norm(d))
    return target if n <= max_step else previous + d * (max_step / n)


def thrust_direction(acc_sp: np.ndarray, max_tilt_rad: float) -> tuple[np.ndarray, bool]:
    """Body z axis (NED, pointing down through the body) for an acceleration setpoint.

    PX4 ``_accelerationControl``: ``body_z = (-a_x, -a_y, g)`` normalised is the
    *negative* thrust direction, then ``limitTilt``. Returns it and whether the
    tilt limit cut it.
    """
    body_z = np.array([-acc_sp[0], -acc_sp[1], G_M_S2])
    body_z /= np.linalg.norm(body_z)
    cos_tilt = body_z[2]
    if cos_tilt >= math.cos(max_tilt_rad):
        return body_z, False
    horiz = body_z[:2] / np.linalg.norm(body_z[:2])
    s, c = math.sin(max_tilt_rad), math.cos(max_tilt_rad)
    return np.array([horiz[0] * s, horiz[1] * s, c]), True


def body_z_to_R(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4 ``bodyzToAttitude``: the attitude with body z ``body_z`` and heading ``yaw_rad``."""
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    body_x = _cross(y_c, body_z)
    body_x /= np.linalg.norm(body_x)
    body_y = _cross(body_z, body_x)
    return np.column_stack([body_x, body_y, body_z])


def attitude_rate_setpoint(R: np.ndarray, R_sp: np.ndarray, gains: np.ndarray,
                           yaw_weight: float, yaw_rate_ff_rad_s: float) -> np.ndarray:
    """PX4 AttitudeControl::update: body-rate setpoint (FRD) from the attitude error.

    The reduced attitude (tilt only) is corrected at full gain, the yaw part of
    the error scaled by ``yaw_weight``; ``gains[2]`` is divided by the weight to
    compensate, as ``setProportionalGain`` does. ``eq = 2 * imag(q_e)``.
    """
    e_z, e_z_d = R[:, 2], R_sp[:, 2]
    axis = _cross(e_z, e_z_d)
    s, c = float(np.linalg.norm(axis)), float(np.dot(e_z, e_z_d))
    if s < 1e-9:
        R_red = R if c > 0 else R_sp
    else:
        k = axis / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R_red = (np.eye(3) + s * K + (1 - c) * K @ K) @ R
    R_mix = R_red.T @ R_sp
    psi_mix = math.atan2(R_mix[1, 0], R_mix[0, 0])
    R_d = R_red @ rot_z(yaw_weight * psi_mix)
    q_e = R_to_quat(R.T @ R_d)  # canonical: w >= 0
    eq = 2.0 * q_e[1:]
    k_att = np.array([gains[0], gains[1], gains[2] / yaw_weight])
    return eq * k_att + R[2, :] * yaw_rate_ff_rad_s


class CascadeController:
    """Position/velocity -> attitude -> rate cascade with mixer and motor lag (see module doc).

    ``update(dt_s, state, target) -> (thrust_n, torque_body_frd_nm)`` where the
    outputs are what the motors actually deliver after lag and saturation.
    """

    def __init__(self, cfg: DroneConfig):
        self.cfg = cfg
        self.hover_thrust_n = cfg.mass_kg * G_M_S2
        self.thrust_max_n = cfg.thrust_to_weight * self.hover_thrust_n
        self.motor_max_n = self.thrust_max_n / 4.0
        d = cfg.arm_length_m / math.sqrt(2.0)
        c = cfg.yaw_moment_per_thrust_m
        # Motors (FRD): front-right CCW, rear-left CCW, front-left CW, rear-right CW (PX4 quad X).
        xs, ys = np.array([d, -d, d, -d]), np.array([d, -d, -d, d])
        spin = np.array([1.0, 1.0, -1.0, -1.0])
        self.B = np.vstack([np.ones(4), -ys, xs, c * spin])  # [thrust; roll; pitch; yaw] = B @ f
        self.B_inv = np.linalg.inv(self.B)
        # Normalised torque 1 = full differential of two motors against the other two.
        half = self.thrust_max_n / 2.0
        self.torque_scale_nm = np.array([half * d, half * d, half * c])
        self.reset()

    def reset(self) -> None:
        """Zero integrators, filters and motors (disarmed or landed)."""
        self.vel_int = np.zeros(3)
        self.rate_int = np.zeros(3)
        self.vel_sp = np.zeros(3)  # slew-limited velocity setpoint
        self.prev_rate = None
        self.motors_n = np.zeros(4)
        self.last_thrust_sp_n = 0.0
        self.last_R_sp = np.eye(3)

    # --- outer loops ---------------------------------------------------------------------

    def _speed_limits(self, t: ControlTarget) -> tuple[float, float, float]:
        c = self.cfg
        pick = lambda v, d: d if v is None else max(0.0, float(v))  # noqa: E731
        return (pick(t.max_speed_xy_m_s, c.max_speed_xy_m_s), pick(t.max_speed_up_m_s, c.max_speed_up_m_s),
                pick(t.max_speed_down_m_s, c.max_speed_down_m_s))

    def velocity_setpoint(self, dt_s: float, state: VehicleState, t: ControlTarget) -> np.ndarray:
        """Position P plus feed-forward, speed limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_*), slew."""
        pos, ff = _nan3(t.position_m), _nan3(t.velocity_m_s)
        kp = np.array([self.cfg.pos_xy_p, self.cfg.pos_xy_p, self.cfg.pos_z_p])
        has_pos = np.isfinite(pos)
        ff0 = np.where(np.isfinite(ff), ff, 0.0)
        v = np.where(has_pos, kp * (np.where(has_pos, pos, 0.0) - state.position_m) + ff0, ff0)
        v_xy_max, v_up, v_down = self._speed_limits(t)
        n = math.hypot(v[0], v[1])
        if n > v_xy_max:
            v[:2] *= v_xy_max / n
        v[2] = min(max(v[2], -v_up), v_down)
        xy = slew(self.vel_sp[:2], v[:2], self.cfg.max_accel_xy_m_s2 * dt_s)
        z = slew(self.vel_sp[2:], v[2:], self.cfg.max_accel_z_m_s2 * dt_s)
        self.vel_sp = np.concatenate([xy, z])
        return self.vel_sp

    def thrust_setpoint(self, dt_s: float, state: VehicleState, vel_sp: np.ndarray, acc_ff=None):
        """Velocity PID (+ acceleration feed-forward) -> (body z axis, collective thrust), anti-windup."""
        c = self.cfg
        err = vel_sp - state.velocity_m_s
        kp = np.array([c.vel_xy_p, c.vel_xy_p, c.vel_z_p])
        ki = np.array([c.vel_xy_i, c.vel_xy_i, c.vel_z_i])
        ff = _nan3(acc_ff)
        acc = kp * err + self.vel_int + np.where(np.isfinite(ff), ff, 0.0)
        body_z, tilted = thrust_direction(acc, math.radians(c.max_tilt_deg))
        collective = c.mass_kg * (G_M_S2 - acc[2]) / body_z[2]
        lo, hi = THRUST_MIN_FRACTION * self.thrust_max_n, self.thrust_max_n
        # Conditional integration: do not wind up an axis that is being limited
        # (NED: a negative z acceleration asks for more thrust).
        grow = ki * err * dt_s
        if tilted:
            grow[:2] = 0.0
        if (collective > hi and grow[2] < 0) or (collective < lo and grow[2] > 0):
            grow[2] = 0.0
        collective = min(max(collective, lo), hi)
        self.vel_int = np.clip(self.vel_int + grow, -G_M_S2, G_M_S2)
        return body_z, collective

    # --- inner loops ---------------------------------------------------------------------

    def rate_torque(self, dt_s: float, rate: np.ndarray, rate_sp: np.ndarray) -> np.ndarray:
        """Rate PID on normalised torque (derivative on the measurement), as RateControl."""
        c = self.cfg
        kp = np.array([c.rate_p, c.rate_p, c.yaw_rate_p])
        ki = np.array([c.rate_i, c.rate_i, c.yaw_rate_i])
        kd = np.array([c.rate_d, c.rate_d, 0.0])
        err = rate_sp - rate
        d_rate = np.zeros(3) if self.prev_rate is None else (rate - self.prev_rate) / dt_s
        self.prev_rate = rate.copy()
        u = kp * err + self.rate_int - kd * d_rate
        self.rate_int = np.clip(self.rate_int + ki * err * dt_s, -RATE_INT_LIM, RATE_INT_LIM)
        return np.clip(u, -1.0, 1.0) * self.torque_scale_nm

    def mix(self, thrust_n: float, torque_nm: np.ndarray) -> np.ndarray:
        """Motor thrusts for (thrust, torques), in [0, motor_max]; yaw is given up first."""
        f_rp = self.B_inv @ np.array([thrust_n, torque_nm[0], torque_nm[1], 0.0])
        f_yaw = self.B_inv @ np.array([0.0, 0.0, 0.0, torque_nm[2]])
        k = 1.0
        for base, dy in zip(f_rp, f_yaw):  # largest share of yaw that keeps every motor in range
            if dy > 1e-12:
                k = min(k, max(0.0, (self.motor_max_n - base) / dy))
            elif dy < -1e-12:
                k = min(k, max(0.0, base / -dy))
        return np.clip(f_rp + k * f_yaw, 0.0, self.motor_max_n)

    def motors_to_wrench(self, dt_s: float, motor_cmd_n: np.ndarray) -> tuple[float, np.ndarray]:
        """First-order motor lag (cfg.motor_time_constant_s), then the delivered wrench."""
        alpha = 1.0 - math.exp(-dt_s / self.cfg.motor_time_constant_s)
        self.motors_n = self.motors_n + alpha * (motor_cmd_n - self.motors_n)
        w = self.B @ self.motors_n
        return float(w[0]), w[1:4].copy()

    # --- one period ----------------------------------------------------------------------

    def update(self, dt_s: float, state: VehicleState, target: ControlTarget) -> tuple[float, np.ndarray]:
        """One control period; returns (collective thrust N, body torque FRD N m) delivered."""
        if dt_s <= 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        if target.idle:
            motors = self.motors_n  # the motors keep their lag state
            self.reset()
            self.motors_n = motors
            cmd = np.full(4, IDLE_THRUST_FRACTION * self.motor_max_n)
            self.last_thrust_sp_n = float(cmd.sum())
            return self.motors_to_wrench(dt_s, cmd)
        vel_sp = self.velocity_setpoint(dt_s, state, target)
        body_z, collective = self.thrust_setpoint(dt_s, state, vel_sp, target.acceleration_m_s2)
        yaw_now = yaw_of(state.R_world_body)
        yaw_sp = yaw_now if target.yaw_rad is None else float(target.yaw_rad)
        yaw_max = math.radians(self.cfg.max_yaw_rate_deg_s)
        yaw_rate_ff = 0.0 if target.yaw_rate_rad_s is None or target.yaw_rad is not None \
            else min(max(float(target.yaw_rate_rad_s), -yaw_max), yaw_max)
        R_sp = body_z_to_R(body_z, yaw_sp)
        gains = np.array([self.cfg.att_p, self.cfg.att_p, self.cfg.yaw_p])
        rate_sp = attitude_rate_setpoint(state.R_world_body, R_sp, gains, self.cfg.yaw_weight, yaw_rate_ff)
        rp_max = math.radians(self.cfg.max_rate_rp_deg_s)
        rate_sp = np.clip(rate_sp, [-rp_max, -rp_max, -yaw_max], [rp_max, rp_max, yaw_max])
        torque = self.rate_torque(dt_s, np.asarray(state.angular_velocity_body_rad_s, float), rate_sp)
        self.last_thrust_sp_n, self.last_R_sp = collective, R_sp
        return self.motors_to_wrench(dt_s, self.mix(collective, torque))
