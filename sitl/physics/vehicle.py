"""The simulated vehicle: rigid body + PX4-like cascade + autopilot + odometry + battery.

``SimVehicle`` implements :class:`sitl.types.AutopilotPort`. The caller owns
simulation time and MuJoCo stepping: call :meth:`SimVehicle.control_step`
once per control period (``world.control_dt_s``), then ``physics_steps``
``mj_step`` calls; :meth:`SimVehicle.step` does both. Telemetry reports the
odometry (drifting), never truth; :meth:`SimVehicle.truth` gives the true
state. Events: "mode", "armed", "landed", "failsafe", "battery" (collisions
are the world's: :func:`sitl.physics.quadrotor.collisions`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from config import SimConfig, load_sim_config
from control.geometry import R_to_quat

from sitl.autopilot.autopilot import Autopilot
from sitl.physics.battery import Battery
from sitl.physics.odometry import Odometry, OdometryEstimate
from sitl.autopilot.px4_control import CascadeController, ControlTarget
from sitl.physics.quadrotor import QuadrotorBody, collisions, minimal_world_mjcf
from sitl.physics.rangefinder import FORWARD_BODY, Rangefinder, cone_directions
from sitl.types import (CommandReply, FlightMode, OffboardSetpoint, SimEvent, Telemetry, VehicleState)
from sitl.physics.wind import Wind


class SimVehicle:
    """One simulated PX4 quadrotor in a MuJoCo model holding ``quadrotor_mjcf(cfg.drone)``."""

    def __init__(self, sim_cfg: SimConfig, model: mujoco.MjModel, data: mujoco.MjData,
                 rng: np.random.Generator):
        self.cfg = sim_cfg
        self.model, self.data = model, data
        self.body = QuadrotorBody(model, data, sim_cfg.drone)
        self.controller = CascadeController(sim_cfg.drone)
        self.autopilot = Autopilot(sim_cfg.autopilot, sim_cfg.drone)
        self.odometry = Odometry(sim_cfg.odometry, rng)
        self.battery = Battery(sim_cfg.battery)
        # Its own stream (spawn leaves rng's state alone: odometry noise stays what it was without it).
        self.rangefinder = Rangefinder(sim_cfg.rangefinder, model, data, self.body.body_id, rng.spawn(1)[0])
        fwd = sim_cfg.rangefinder_forward
        self.rangefinder_forward = Rangefinder(fwd, model, data, self.body.body_id, rng.spawn(1)[0],
                                               cone_directions(FORWARD_BODY, fwd.fov_deg, fwd.rays))
        # spawned last, and only for gusts: still air leaves every other stream as it was
        self.wind = Wind(sim_cfg.wind, rng.spawn(1)[0] if sim_cfg.wind.gust_std_m_s > 0 else None)
        w = sim_cfg.world
        self.control_dt_s = w.control_dt_s
        self.physics_steps = round(w.control_dt_s / w.physics_dt_s)
        self.time_s = 0.0
        self.thrust_n = 0.0
        self.torque_nm = np.zeros(3)
        self.target: ControlTarget | None = None
        self._last_control_s: float | None = None

    # --- time ----------------------------------------------------------------------------

    def _sense(self, now_s: float) -> OdometryEstimate:
        """Odometry at ``now_s`` (the first call fixes the EKF origin where the drone stands)."""
        if self.odometry.last is None or now_s > self.odometry.last.time_s:
            self.autopilot.est = self.odometry.update(now_s, self.body.state())
        self.autopilot.now_s = max(self.autopilot.now_s, now_s)
        self.autopilot.battery_pct = self.battery.remaining_pct
        return self.odometry.last

    def control_step(self, now_s: float) -> None:
        """One control period at ``now_s``: sense, battery, autopilot, cascade, wrench."""
        dt = self.control_dt_s if self._last_control_s is None else now_s - self._last_control_s
        if dt <= 0:
            raise ValueError(f"control_step time must increase: {now_s} after {self._last_control_s}")
        self._last_control_s, self.time_s = now_s, now_s
        est = self._sense(now_s)
        bat = self.battery.update(dt, self.thrust_n / self.controller.hover_thrust_n)
        self.target = self.autopilot.update(now_s, est, self.thrust_n, bat.remaining_pct)
        if self.target is None:
            self.controller.reset()
            self.thrust_n, self.torque_nm = 0.0, np.zeros(3)
        else:
            self.thrust_n, self.torque_nm = self.controller.update(dt, est.as_state(), self.target)
        self.wind.step(dt)
        self.body.apply_wrench(self.thrust_n, self.torque_nm, None if self.wind.still else self.wind.velocity_ned())

    def step(self, now_s: float) -> None:
        """:meth:`control_step` then the control period's whole number of ``mj_step`` calls."""
        if abs(self.model.opt.timestep - self.cfg.world.physics_dt_s) > 1e-12:
            raise ValueError(f"model timestep {self.model.opt.timestep} s differs from "
                             f"world.physics_dt_s {self.cfg.world.physics_dt_s} s")
        self.control_step(now_s)
        for _ in range(self.physics_steps):
            mujoco.mj_step(self.model, self.data)

    # --- state ---------------------------------------------------------------------------

    def truth(self) -> VehicleState:
        return self.body.state()

    def collisions(self) -> list[str]:
        """Geoms other than the ground that the drone touches now."""
        return collisions(self.model, self.data, self.body)

    def telemetry(self) -> Telemetry:
        est = self._sense(self.time_s)
        ap, bat = self.autopilot, self.battery
        home = np.zeros(3) if ap.home_m is None else ap.home_m.copy()
        return Telemetry(time_s=self.time_s, position_m=est.position_m.copy(), velocity_m_s=est.velocity_m_s.copy(),
                         attitude_quat_wxyz=R_to_quat(est.R_world_body),
                         angular_velocity_body_rad_s=est.angular_velocity_body_rad_s.copy(),
                         armed=ap.armed, mode=ap.mode, landed_state=ap.landed_state,
                         battery_voltage_v=bat.voltage_v, battery_remaining_pct=bat.remaining_pct,
                         battery_current_a=bat.current_a, home_position_m=home,
                         range_down_m=self.rangefinder.sample(self.time_s, self.body.state),
                         range_limits_m=self.rangefinder.limits_m,
                         range_forward_m=self.rangefinder_forward.sample(self.time_s, self.body.state),
                         range_forward_limits_m=self.rangefinder_forward.limits_m,
                         range_forward_fov_rad=float(np.radians(self.cfg.rangefinder_forward.fov_deg)))

    # --- AutopilotPort commands ----------------------------------------------------------

    def arm(self, now_s: float) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.arm(now_s)

    def disarm(self, now_s: float, force: bool = False) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.disarm(now_s, force)

    def takeoff(self, now_s: float, altitude_m: float | None = None) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.takeoff(now_s, altitude_m)

    def land(self, now_s: float) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.land(now_s)

    def return_to_launch(self, now_s: float) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.return_to_launch(now_s)

    def set_mode(self, now_s: float, mode: FlightMode) -> CommandReply:
        self._sense(now_s)
        return self.autopilot.set_mode(now_s, mode)

    def offboard_setpoint(self, now_s: float, setpoint: OffboardSetpoint) -> None:
        self._sense(now_s)
        self.autopilot.offboard_setpoint(now_s, setpoint)

    def heartbeat(self, now_s: float) -> None:
        self.autopilot.heartbeat(now_s)

    def get_param(self, name: str) -> float | None:
        return self.autopilot.get_param(name)

    def set_param(self, name: str, value: float) -> bool:
        return self.autopilot.set_param(name, value)

    def param_names(self) -> list[str]:
        return self.autopilot.param_names()

    def pop_events(self) -> list[SimEvent]:
        return self.autopilot.pop_events()


def standalone_vehicle(sim_cfg: SimConfig | None = None, seed: int = 0, boxes: tuple = ()) -> SimVehicle:
    """A vehicle in a tiny world of its own (ground plane + ``boxes``), resting at the origin.

    For tests and in-process experiments without the car scene; ``boxes`` as in
    :func:`sitl.physics.quadrotor.minimal_world_mjcf`.
    """
    cfg = load_sim_config() if sim_cfg is None else sim_cfg
    model = mujoco.MjModel.from_xml_string(minimal_world_mjcf(cfg.drone, cfg.world.physics_dt_s, boxes))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return SimVehicle(cfg, model, data, np.random.default_rng(seed))
