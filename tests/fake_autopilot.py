"""A small, honest ``AutopilotPort`` for testing the MAVLink face without MuJoCo.

Kinematics, not dynamics: velocity follows its command with a first-order lag
and integrates into position; yaw integrates the yaw rate. PX4's rules that a
client meets are kept: arming only on the ground, disarming in the air only
forced, OFFBOARD only after setpoints arrived (and within COM_OF_LOSS_T of
the last one, else HOLD and a "failsafe" event), takeoff climbs to
MIS_TAKEOFF_ALT then holds, land descends at MPC_LAND_SPEED and disarms on
touchdown. Times are simulation seconds passed in; nothing reads a clock.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from control.geometry import R_to_quat, euler_to_R
from sitl.types import (CommandReply, CommandResult, FlightMode, LandedState, OffboardSetpoint, SetpointFrame,
                        SimEvent, Telemetry)

VELOCITY_TAU_S = 0.25  # first-order lag of the velocity response
HOLD_GAIN_1_S = 1.0  # position hold: velocity command per metre of error
_NOT_ARMABLE = (FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.RETURN)
_DEFAULT_PARAMS = {"MIS_TAKEOFF_ALT": 2.5, "COM_OF_LOSS_T": 1.0, "MPC_LAND_SPEED": 0.7, "MPC_TKO_SPEED": 1.5}


def _deny(reason: str, result: CommandResult = CommandResult.DENIED) -> CommandReply:
    return CommandReply(result, reason)


class FakeAutopilot:
    """Implements ``sitl.types.AutopilotPort``; call :meth:`step` to advance it."""

    def __init__(self, params: dict[str, float] | None = None):
        self.params = dict(_DEFAULT_PARAMS, **(params or {}))
        self.position_m = np.zeros(3)
        self.velocity_m_s = np.zeros(3)
        self.yaw_rad = 0.0
        self.yaw_rate_rad_s = 0.0
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed = True
        self.time_s = 0.0
        self.setpoint: OffboardSetpoint | None = None
        self.setpoint_time_s = -math.inf
        self.hold_m = np.zeros(3)
        self.target_down_m = 0.0
        self.calls: list[tuple[str, float]] = []  # (command, now_s), to count what reached the vehicle
        self._events: list[SimEvent] = []

    # --- AutopilotPort ----------------------------------------------------------------------

    def telemetry(self) -> Telemetry:
        R = euler_to_R(0.0, 0.0, self.yaw_rad)
        state = LandedState.ON_GROUND if self.landed else LandedState.IN_AIR
        if self.mode == FlightMode.TAKEOFF and self.armed:
            state = LandedState.TAKEOFF
        elif self.mode == FlightMode.LAND and not self.landed:
            state = LandedState.LANDING
        return Telemetry(self.time_s, self.position_m.copy(), self.velocity_m_s.copy(), R_to_quat(R),
                         np.array([0.0, 0.0, self.yaw_rate_rad_s]), self.armed, self.mode, state,
                         battery_voltage_v=16.0, battery_remaining_pct=80.0, battery_current_a=12.0 if self.armed else 0.5)

    def arm(self, now_s: float) -> CommandReply:
        self.calls.append(("arm", now_s))
        if self.armed:
            return CommandReply(CommandResult.ACCEPTED)
        if self.mode in _NOT_ARMABLE:
            return _deny(f"Arming denied: not in {self.mode.name}")
        if self.mode == FlightMode.OFFBOARD and not self._setpoints_fresh(now_s):
            return _deny("Arming denied: no offboard setpoints")
        self._set_armed(now_s, True)
        return CommandReply(CommandResult.ACCEPTED)

    def disarm(self, now_s: float, force: bool = False) -> CommandReply:
        self.calls.append(("disarm", now_s))
        if not self.landed and not force:
            return _deny("Disarming denied: not landed")
        self._set_armed(now_s, False)
        return CommandReply(CommandResult.ACCEPTED)

    def takeoff(self, now_s: float, altitude_m: float | None = None) -> CommandReply:
        self.calls.append(("takeoff", now_s))
        if not self.armed:
            return _deny("Takeoff denied: disarmed", CommandResult.TEMPORARILY_REJECTED)
        height = self.params["MIS_TAKEOFF_ALT"] if altitude_m is None else altitude_m
        self.target_down_m = -height
        self.hold_m = np.array([self.position_m[0], self.position_m[1], -height])
        self._set_mode(now_s, FlightMode.TAKEOFF)
        return CommandReply(CommandResult.ACCEPTED)

    def land(self, now_s: float) -> CommandReply:
        self.calls.append(("land", now_s))
        self._set_mode(now_s, FlightMode.LAND)
        return CommandReply(CommandResult.ACCEPTED)

    def return_to_launch(self, now_s: float) -> CommandReply:
        self.calls.append(("rtl", now_s))
        self._set_mode(now_s, FlightMode.RETURN)
        return CommandReply(CommandResult.ACCEPTED)

    def set_mode(self, now_s: float, mode: FlightMode) -> CommandReply:
        self.calls.append((f"mode {mode.name}", now_s))
        if mode == FlightMode.OFFBOARD and not self._setpoints_fresh(now_s):
            return _deny("Switching to Offboard denied: no setpoints")
        if mode in (FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.MISSION):
            return _deny(f"Switching to {mode.name} denied: not available in simulation")
        if mode == FlightMode.TAKEOFF:
            return self.takeoff(now_s)
        self.hold_m = self.position_m.copy()
        self._set_mode(now_s, mode)
        return CommandReply(CommandResult.ACCEPTED)

    def offboard_setpoint(self, now_s: float, setpoint: OffboardSetpoint) -> None:
        self.setpoint = setpoint
        self.setpoint_time_s = now_s

    def get_param(self, name: str) -> float | None:
        return self.params.get(name)

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params or value < 0:
            return False
        self.params[name] = float(value)
        return True

    def param_names(self) -> list[str]:
        return sorted(self.params)

    def pop_events(self) -> list[SimEvent]:
        out, self._events = self._events, []
        return out

    # --- simulation ---------------------------------------------------------------------------

    def step(self, now_s: float) -> float:
        """Advance to ``now_s``: mode logic, then the velocity lag and integration; returns ``now_s``."""
        dt = max(0.0, now_s - self.time_s)
        self.time_s = now_s
        if dt == 0.0:
            return now_s
        v_cmd, self.yaw_rate_rad_s = self._command(now_s)
        alpha = 1.0 - math.exp(-dt / VELOCITY_TAU_S)
        self.velocity_m_s = self.velocity_m_s + alpha * (v_cmd - self.velocity_m_s)
        self.position_m = self.position_m + self.velocity_m_s * dt
        self.yaw_rad = math.remainder(self.yaw_rad + self.yaw_rate_rad_s * dt, 2 * math.pi)
        if self.position_m[2] >= 0.0:
            self.position_m[2] = 0.0
            self.velocity_m_s[2] = min(self.velocity_m_s[2], 0.0)
        self.landed = self.position_m[2] > -0.05 and self.mode not in (FlightMode.TAKEOFF, FlightMode.OFFBOARD)
        if self.landed and self.armed and self.mode == FlightMode.LAND:
            self._set_armed(now_s, False)  # PX4's land detector, without COM_DISARM_LAND's delay
        return now_s

    def _command(self, now_s: float) -> tuple[np.ndarray, float]:
        if self.mode == FlightMode.OFFBOARD and not self._setpoints_fresh(now_s):
            self._events.append(SimEvent(now_s, "failsafe", {"reason": "offboard setpoints lost, holding"}))
            self.hold_m = self.position_m.copy()
            self._set_mode(now_s, FlightMode.HOLD)
        if not self.armed:
            return np.zeros(3), 0.0
        if self.mode == FlightMode.OFFBOARD:
            return self._offboard_command()
        if self.mode == FlightMode.TAKEOFF:
            if abs(self.position_m[2] - self.target_down_m) < 0.05:
                self._set_mode(now_s, FlightMode.HOLD)  # PX4 loiters after its takeoff
            else:
                return self._toward(self.hold_m, self.params["MPC_TKO_SPEED"]), 0.0
        if self.mode == FlightMode.LAND:
            return np.array([0.0, 0.0, self.params["MPC_LAND_SPEED"]]), 0.0
        if self.mode == FlightMode.RETURN:  # home at the current altitude, then land
            if np.hypot(*self.position_m[:2]) < 0.3:
                self._set_mode(now_s, FlightMode.LAND)
            return self._toward(np.array([0.0, 0.0, self.position_m[2]])), 0.0
        return self._toward(self.hold_m), 0.0

    def _toward(self, target_m: np.ndarray, max_m_s: float = 3.0) -> np.ndarray:
        return np.clip(HOLD_GAIN_1_S * (np.asarray(target_m) - self.position_m), -max_m_s, max_m_s)

    def _offboard_command(self) -> tuple[np.ndarray, float]:
        sp = self.setpoint
        v = np.zeros(3)
        if sp.position_m is not None:
            target = np.where(np.isnan(sp.position_m), self.position_m, sp.position_m)
            v = self._toward(target)
        if sp.velocity_m_s is not None:
            v_sp = np.nan_to_num(np.asarray(sp.velocity_m_s, dtype=float))
            if sp.frame == SetpointFrame.BODY_NED:
                c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
                v_sp = np.array([c * v_sp[0] - s * v_sp[1], s * v_sp[0] + c * v_sp[1], v_sp[2]])
            v = v + v_sp
        yaw_rate = 0.0
        if sp.yaw_rate_rad_s is not None:
            yaw_rate = sp.yaw_rate_rad_s
        elif sp.yaw_rad is not None:
            yaw_rate = 2.0 * math.remainder(sp.yaw_rad - self.yaw_rad, 2 * math.pi)
        return v, yaw_rate

    def _setpoints_fresh(self, now_s: float) -> bool:
        return self.setpoint is not None and now_s - self.setpoint_time_s <= self.params["COM_OF_LOSS_T"]

    def _set_mode(self, now_s: float, mode: FlightMode) -> None:
        if mode != self.mode:
            self._events.append(SimEvent(now_s, "mode", {"from": self.mode.name, "to": mode.name}))
            self.mode = mode

    def _set_armed(self, now_s: float, armed: bool) -> None:
        if armed != self.armed:
            self._events.append(SimEvent(now_s, "armed", {"armed": armed}))
            self.armed = armed
            if armed:
                self.hold_m = self.position_m.copy()


class RecordingPort:
    """Wraps any ``AutopilotPort``; stamps each offboard setpoint with ``perf_counter`` on arrival."""

    def __init__(self, port):
        self._port = port
        self.lock = threading.Lock()
        self.setpoint_log: list[tuple[float, OffboardSetpoint]] = []

    def offboard_setpoint(self, now_s: float, setpoint: OffboardSetpoint) -> None:
        with self.lock:
            self.setpoint_log.append((time.perf_counter(), setpoint))
        self._port.offboard_setpoint(now_s, setpoint)

    def __getattr__(self, name):
        return getattr(self._port, name)


def lockstep_stepper(vehicle):
    """``step(now_s)`` for a ``SimVehicle``: whole control periods up to ``now_s``; returns its time."""
    def step(now_s: float) -> float:
        while vehicle.time_s + vehicle.control_dt_s <= now_s:
            vehicle.step(vehicle.time_s + vehicle.control_dt_s)
        return vehicle.time_s
    return step


class RealtimeLoop:
    """Runs ``step`` + ``face.poll`` + ``face.send_due`` in a thread, simulation time following wall time.

    ``step(wall_s)`` advances the vehicle and returns the simulation time to give
    the face (a vehicle stepping in whole control periods lags the wall clock a little).
    """

    def __init__(self, face, step, period_s: float = 0.004):
        self.face, self.step, self.period_s = face, step, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-face", daemon=True)
        self.error: BaseException | None = None
        self.events: list = []  # what the face handed on from the port (the owner's log)
        self.t0 = time.monotonic()

    def wall_s(self) -> float:
        return time.monotonic() - self.t0

    def _run(self) -> None:
        try:
            next_s = self.wall_s()
            while not self._stop.is_set():
                now = self.step(self.wall_s())
                self.face.poll(now)
                self.face.send_due(now)
                self.events.extend(self.face.pop_events())
                next_s += self.period_s
                while self.face.wait(max(0.0, next_s - self.wall_s())):
                    self.face.poll(now)  # setpoints reach the port without waiting a period
                if next_s < self.wall_s() - self.period_s:
                    next_s = self.wall_s()
        except BaseException as exc:  # surfaced by stop()
            self.error = exc

    def __enter__(self) -> "RealtimeLoop":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self.error is not None:
            raise RuntimeError("the face's loop failed") from self.error
