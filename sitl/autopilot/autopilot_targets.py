"""What the simulated PX4 flies in each flight mode: the cascade's ``ControlTarget`` per period.

PX4's flight tasks and navigator: HOLD (and POSCTL with centred sticks) brakes along a
constant-deceleration path from where it was entered and holds the end of it; TAKEOFF climbs at
MPC_TKO_SPEED to its altitude, then hands over to HOLD; LAND descends at MPC_LAND_SPEED; RETURN
climbs (or stays higher), flies home, then descends; OFFBOARD flies the newest setpoint (a
position, a velocity or both; body velocities turned by the current heading).

:class:`ModeTargets` is mixed into ``sitl.autopilot.autopilot.Autopilot``, which decides the mode (commands,
failsafes, the land detector) and keeps the state the targets read: the clock (``now_s``),
``on_ground``, ``home_m``, the parameters (``p``), the point held and the velocity at HOLD's entry
(``_hold``, ``_brake``), the take-off target (``_takeoff``), RETURN's phase and altitude
(``_rtl_phase``, ``_rtl_z``) and the offboard setpoint (``_sp``, ``_sp_position_m``). The targets
advance RETURN's phases, and a take-off that reached its altitude switches the mode to HOLD
(``_switch``).
"""

from __future__ import annotations

import math

import numpy as np

from control.geometry import rot_z

from sitl.physics.odometry import OdometryEstimate
from sitl.autopilot.px4_control import ControlTarget
from sitl.types import FlightMode, SetpointFrame

TAKEOFF_ACCEPT_M = 0.15
RTL_ALT_ACCEPT_M = 0.3
RTL_HOME_ACCEPT_M = 0.5
BRAKE_DECEL_M_S2 = 2.0  # HOLD entered while moving: brake at this rate, hold where it stops
# Horizontal speed under which the drone counts as still: RETURN descends over home only below it,
# and the land detector (sitl/autopilot/autopilot.py) declares landed only below it.
LAND_MAX_VXY_M_S = 0.3


class ModeTargets:
    """The ``_target_<mode>(est)`` methods ``Autopilot.update`` calls for the mode it is in."""

    def _limits(self, **over) -> dict:
        lim = dict(max_speed_xy_m_s=self.p("MPC_XY_VEL_MAX"), max_speed_up_m_s=self.p("MPC_Z_VEL_MAX_UP"),
                   max_speed_down_m_s=self.p("MPC_Z_VEL_MAX_DN"))
        lim.update(over)
        return lim

    def _target_hold(self, est: OdometryEstimate) -> ControlTarget:
        """Brake along a constant-deceleration path from the entry point, then hold its end."""
        pos, yaw = self._hold
        v0, t0 = self._brake
        speed = float(np.linalg.norm(v0))
        vff, aff = np.zeros(3), np.zeros(3)
        if speed > 1e-3:
            t_stop = speed / BRAKE_DECEL_M_S2
            tau = min(self.now_s - t0, t_stop)
            pos = pos + v0 * tau - 0.5 * (v0 / t_stop) * tau ** 2
            vff = v0 * (1.0 - tau / t_stop)
            aff = -v0 / t_stop if tau < t_stop else aff
        return ControlTarget(position_m=tuple(pos), velocity_m_s=tuple(vff), acceleration_m_s2=tuple(aff),
                             yaw_rad=yaw, **self._limits())

    _target_posctl = _target_hold

    def _target_takeoff(self, est: OdometryEstimate) -> ControlTarget:
        target, yaw = self._takeoff
        if not self.on_ground and abs(est.position_m[2] - target[2]) < TAKEOFF_ACCEPT_M:
            self._switch(FlightMode.HOLD, "takeoff complete")
            self._hold, self._brake = (target.copy(), yaw), (np.zeros(3), self.now_s)
            return self._target_hold(est)
        return ControlTarget(position_m=tuple(target), yaw_rad=yaw,
                             **self._limits(max_speed_up_m_s=self.p("MPC_TKO_SPEED")))

    def _descend(self, xy: np.ndarray, yaw: float) -> ControlTarget:
        speed = self.p("MPC_LAND_SPEED")
        return ControlTarget(position_m=(xy[0], xy[1], math.nan), velocity_m_s=(0.0, 0.0, speed),
                             yaw_rad=yaw, **self._limits(max_speed_down_m_s=speed))

    def _target_land(self, est: OdometryEstimate) -> ControlTarget:
        pos, yaw = self._hold
        return self._descend(pos, yaw)

    def _target_return(self, est: OdometryEstimate) -> ControlTarget:
        start, yaw = self._hold
        home = self.home_m
        if self._rtl_phase == "climb":
            if abs(est.position_m[2] - self._rtl_z) < RTL_ALT_ACCEPT_M:
                self._rtl_phase = "cruise"
            return ControlTarget(position_m=(start[0], start[1], self._rtl_z), yaw_rad=yaw, **self._limits())
        if self._rtl_phase == "cruise":
            near = math.hypot(*(est.position_m[:2] - home[:2])) < RTL_HOME_ACCEPT_M
            if near and math.hypot(*est.velocity_m_s[:2]) < LAND_MAX_VXY_M_S:
                self._rtl_phase = "land"
            return ControlTarget(position_m=(home[0], home[1], self._rtl_z), yaw_rad=yaw, **self._limits())
        return self._descend(home, yaw)

    def _target_offboard(self, est: OdometryEstimate) -> ControlTarget:
        sp = self._sp
        vel = None if sp.velocity_m_s is None else np.asarray(sp.velocity_m_s, dtype=float)
        if vel is not None and sp.frame == SetpointFrame.BODY_NED:
            vel = rot_z(est.yaw_rad) @ vel  # forward/right/down of the current heading
        pos = self._sp_position_m
        if pos is None and vel is None:
            vel = np.zeros(3)
        # A yaw wins over a yaw rate; with neither, the heading is held (rate 0).
        yaw_rate = None if sp.yaw_rad is not None else (sp.yaw_rate_rad_s or 0.0)
        return ControlTarget(position_m=None if pos is None else tuple(pos),
                             velocity_m_s=None if vel is None else tuple(vel),
                             yaw_rad=sp.yaw_rad, yaw_rate_rad_s=yaw_rate, **self._limits())
