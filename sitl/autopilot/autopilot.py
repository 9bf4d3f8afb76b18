"""PX4's commander/navigator behaviour as a pure, time-driven state machine.

It works on the odometry estimate (as PX4 on its EKF), never on truth, and
turns commands, offboard setpoints and failsafes into a :class:`ControlTarget`
per control period. What it follows from PX4 (commander, navigator, land detector):

- arming is allowed in POSCTL, HOLD, TAKEOFF and OFFBOARD (with fresh
  setpoints), denied in LAND and RETURN and below the low-battery threshold;
  arming in TAKEOFF takes off (QGroundControl's flow); home is set at arming;
- TAKEOFF climbs at MPC_TKO_SPEED to MIS_TAKEOFF_ALT (or the asked altitude)
  above home, then holds there in HOLD;
- HOLD (and POSCTL with centred sticks) holds the braking point where it was entered;
- LAND descends at MPC_LAND_SPEED; the land detector (low thrust, no motion,
  for LAND_DETECT_S) declares landed, and the vehicle is in the air again once it
  climbs (LIFTOFF_VZ_M_S) or rises AIRBORNE_HEIGHT_M; auto-disarm after COM_DISARM_LAND, or
  COM_DISARM_PRFLT after arming without taking off;
- RETURN climbs to RTL_RETURN_ALT above home (or stays higher), flies home, lands;
- OFFBOARD is refused (TEMPORARILY_REJECTED) unless a setpoint arrived within
  ``offboard_fresh_s``; no setpoint for COM_OF_LOSS_T -> COM_OBL_RC_ACT
  (hold by default) with a "failsafe" event;
- battery low -> RETURN, critical -> LAND (each once, with events);
- data link lost: in flight, no HEARTBEAT from a ground station or companion (``heartbeat()``) for
  COM_DL_LOSS_T after one was heard -> NAV_DLL_ACT (land by default here), once per loss, with a
  "failsafe" event. With offboard loss first (COM_OF_LOSS_T, Hold) this is how an app that died
  mid-flight is survived: Hold, then Land. In-process links (lockstep) send no heartbeats: never armed.

What each mode flies (the target per period) is sitl/autopilot/autopilot_targets.py.
"""

from __future__ import annotations

import math

import numpy as np

from config import AutopilotConfig, DroneConfig
from control.geometry import rot_z

from sitl.autopilot.autopilot_targets import LAND_MAX_VXY_M_S, ModeTargets
from sitl.physics.odometry import OdometryEstimate
from sitl.autopilot.px4_control import G_M_S2, ControlTarget
from sitl.types import (CommandReply, CommandResult, FlightMode, LandedState, OffboardSetpoint, SetpointFrame,
                        SimEvent)

LAND_DETECT_S = 1.0  # land detector: conditions held this long -> landed
LAND_MAX_VZ_M_S = 0.15  # and LAND_MAX_VXY_M_S horizontally (sitl/autopilot/autopilot_targets.py: RETURN uses it too)
LAND_MAX_THRUST_RATIO = 0.8  # of hover thrust
AIRBORNE_HEIGHT_M = 0.3  # above the touchdown point: in the air
# climbing faster than this: lifted off, whatever the height (as PX4's land detector leaves "landed" as
# soon as the vehicle moves up under thrust). Without it a HOLD or LAND in the first 0.3 m of a take-off
# found the vehicle still "on the ground" and idled its motors: it dropped back at 1.5 m/s (a hard ground
# impact) when the app's perception worker died 0.4 s after the take-off command (tests/e2e/test_runner.py).
LIFTOFF_VZ_M_S = 0.3
ARMABLE = (FlightMode.POSCTL, FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.OFFBOARD)
SUPPORTED = ARMABLE + (FlightMode.LAND, FlightMode.RETURN)
OBL_ACTIONS = {3.0: "return", 4.0: "land", 5.0: "hold"}  # COM_OBL_RC_ACT values
ACTION_MODES = {"hold": FlightMode.HOLD, "land": FlightMode.LAND, "return": FlightMode.RETURN}
DLL_ACTIONS = {0.0: "none", 1.0: "hold", 2.0: "return", 3.0: "land"}  # NAV_DLL_ACT values (PX4's)
_R = CommandResult


def _params(cfg: AutopilotConfig, drone: DroneConfig) -> dict[str, list]:
    """PX4 parameter name -> [value, lo, hi] (BAT_*_THR as fractions, like PX4)."""
    action = {v: k for k, v in OBL_ACTIONS.items()}[cfg.offboard_loss_action]
    dll = {v: k for k, v in DLL_ACTIONS.items()}[cfg.datalink_loss_action]
    return {
        "COM_DL_LOSS_T": [cfg.datalink_loss_timeout_s, 1.0, 300.0],
        "NAV_DLL_ACT": [dll, 0.0, 3.0],
        "MIS_TAKEOFF_ALT": [cfg.takeoff_alt_m, 0.5, 100.0],
        "MPC_TKO_SPEED": [cfg.takeoff_speed_m_s, 0.1, 10.0],
        "MPC_LAND_SPEED": [cfg.land_speed_m_s, 0.1, 5.0],
        "MPC_XY_VEL_MAX": [drone.max_speed_xy_m_s, 0.1, 30.0],
        "MPC_Z_VEL_MAX_UP": [drone.max_speed_up_m_s, 0.1, 20.0],
        "MPC_Z_VEL_MAX_DN": [drone.max_speed_down_m_s, 0.1, 20.0],
        "RTL_RETURN_ALT": [cfg.return_alt_m, 1.0, 200.0],
        "COM_OF_LOSS_T": [cfg.offboard_loss_timeout_s, 0.1, 60.0],
        "COM_OBL_RC_ACT": [action, 3.0, 5.0],
        "COM_DISARM_LAND": [cfg.disarm_after_land_s, 0.0, 60.0],
        "COM_DISARM_PRFLT": [cfg.disarm_preflight_s, 0.0, 600.0],
        "BAT_LOW_THR": [cfg.low_battery_pct / 100.0, 0.0, 1.0],
        "BAT_CRIT_THR": [cfg.critical_battery_pct / 100.0, 0.0, 1.0],
    }


class Autopilot(ModeTargets):
    """Modes, arming, failsafes and params; ``update()`` once per control period (what each mode
    flies: :class:`sitl.autopilot.autopilot_targets.ModeTargets`)."""

    def __init__(self, cfg: AutopilotConfig, drone_cfg: DroneConfig):
        self.cfg, self.drone_cfg = cfg, drone_cfg
        self.params = _params(cfg, drone_cfg)
        self.hover_thrust_n = drone_cfg.mass_kg * G_M_S2
        self.mode = FlightMode.POSCTL
        self.armed = False
        self.on_ground = True
        self.home_m: np.ndarray | None = None
        self.est: OdometryEstimate | None = None
        self.now_s = 0.0
        self._events: list[SimEvent] = []
        self._sp: OffboardSetpoint | None = None
        self._sp_time_s = -math.inf
        self._sp_position_m: np.ndarray | None = None  # offboard position setpoint, local NED
        self._hold: tuple[np.ndarray, float] = (np.zeros(3), 0.0)  # (position, yaw) held
        self._brake: tuple[np.ndarray, float] = (np.zeros(3), 0.0)  # (velocity, time) at HOLD entry
        self._takeoff: tuple[np.ndarray, float] = (np.zeros(3), 0.0)
        self._takeoff_alt_m: float | None = None
        self._rtl_phase, self._rtl_z = "climb", 0.0
        self._ground_z: float | None = None
        self._still_since: float | None = None
        self._landed_at_s: float | None = None
        self._armed_at_s = 0.0
        self._flown = False
        self._battery_level = "ok"
        self.battery_pct = 100.0  # the latest reading, set by update() and by the vehicle
        self._heartbeat_s: float | None = None  # the last ground-station / companion HEARTBEAT (None: never)
        self._datalink_lost = False

    # --- params --------------------------------------------------------------------------

    def p(self, name: str) -> float:
        return self.params[name][0]

    def get_param(self, name: str) -> float | None:
        return self.params[name][0] if name in self.params else None

    def set_param(self, name: str, value: float) -> bool:
        """Set a known parameter inside its range; False (unchanged) otherwise."""
        if name not in self.params or not math.isfinite(value):
            return False
        _, lo, hi = self.params[name]
        if not lo <= value <= hi or (name == "COM_OBL_RC_ACT" and float(value) not in OBL_ACTIONS) \
                or (name == "NAV_DLL_ACT" and float(value) not in DLL_ACTIONS):
            return False
        self.params[name][0] = float(value)
        return True

    def param_names(self) -> list[str]:
        return sorted(self.params)

    # --- state seen from outside ---------------------------------------------------------

    @property
    def landed_state(self) -> LandedState:
        if self.on_ground:
            return LandedState.ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == FlightMode.LAND or (self.mode == FlightMode.RETURN and self._rtl_phase == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def pop_events(self) -> list[SimEvent]:
        events, self._events = self._events, []
        return events

    def _event(self, kind: str, **detail) -> None:
        self._events.append(SimEvent(self.now_s, kind, detail))

    def _switch(self, mode: FlightMode, reason: str) -> None:
        if mode != self.mode:
            self._event("mode", mode=mode.name, previous=self.mode.name, reason=reason)
        self.mode = mode
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            self._enter_hold()

    def _enter_hold(self) -> None:
        e = self.est
        if e is None:
            return
        self._hold = (e.position_m.copy(), e.yaw_rad)
        self._brake = (e.velocity_m_s.copy(), self.now_s)

    # --- commands (COMMAND_LONG answers) -------------------------------------------------

    def arm(self, now_s: float) -> CommandReply:
        self.now_s = now_s
        if self.armed:
            return CommandReply(_R.ACCEPTED)
        if self.est is None:
            return CommandReply(_R.TEMPORARILY_REJECTED, "Arming denied: no position estimate yet")
        if self.mode not in ARMABLE:
            return CommandReply(_R.DENIED, f"Arming denied: not possible in {self.mode.name}; "
                                           "switch to Hold or Position first")
        if self.battery_pct <= 100 * self.p("BAT_LOW_THR"):
            return CommandReply(_R.DENIED, f"Arming denied: battery low ({self.battery_pct:.0f} %)")
        if self.mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            return CommandReply(_R.DENIED, "Arming denied: no offboard setpoints")
        self.armed, self._armed_at_s, self._flown = True, now_s, False
        self.home_m = self.est.position_m.copy()
        self._landed_at_s = None
        self._event("armed", armed=True)
        if self.mode == FlightMode.TAKEOFF:
            self._start_takeoff(self._takeoff_alt_m)
        elif self.mode in (FlightMode.HOLD, FlightMode.POSCTL):
            self._enter_hold()
        return CommandReply(_R.ACCEPTED)

    def disarm(self, now_s: float, force: bool = False, reason: str = "command") -> CommandReply:
        self.now_s = now_s
        if not self.armed:
            return CommandReply(_R.ACCEPTED)
        if not self.on_ground and not force:
            return CommandReply(_R.DENIED, "Disarming denied: not landed")
        self.armed = False
        self._event("armed", armed=False, reason=reason)
        return CommandReply(_R.ACCEPTED)

    def takeoff(self, now_s: float, altitude_m: float | None = None) -> CommandReply:
        """NAV_TAKEOFF: climb to ``altitude_m`` above home (None or NaN: MIS_TAKEOFF_ALT)."""
        self.now_s = now_s
        if altitude_m is not None and math.isfinite(altitude_m) and altitude_m <= 0:
            return CommandReply(_R.DENIED, f"Takeoff denied: altitude {altitude_m} m is not above home")
        if self.est is None:
            return CommandReply(_R.TEMPORARILY_REJECTED, "Takeoff denied: no position estimate yet")
        self._switch(FlightMode.TAKEOFF, "command")
        self._takeoff_alt_m = altitude_m  # kept for arming in TAKEOFF
        if self.armed:
            self._start_takeoff(altitude_m)
        return CommandReply(_R.ACCEPTED)

    def _start_takeoff(self, altitude_m: float | None) -> None:
        alt = self.p("MIS_TAKEOFF_ALT") if altitude_m is None or not math.isfinite(altitude_m) else altitude_m
        home = self.home_m if self.home_m is not None else self.est.position_m
        target = np.array([self.est.position_m[0], self.est.position_m[1], home[2] - alt])
        self._takeoff = (target, self.est.yaw_rad)

    def land(self, now_s: float) -> CommandReply:
        self.now_s = now_s
        self._switch(FlightMode.LAND, "command")
        self._enter_land()
        return CommandReply(_R.ACCEPTED)

    def _enter_land(self) -> None:
        if self.est is not None:
            self._hold = (self.est.position_m.copy(), self.est.yaw_rad)

    def return_to_launch(self, now_s: float, reason: str = "command") -> CommandReply:
        self.now_s = now_s
        if self.home_m is None or self.est is None:
            return CommandReply(_R.DENIED, "Return denied: no home position")
        self._switch(FlightMode.RETURN, reason)
        self._rtl_phase = "climb"
        self._rtl_z = min(self.est.position_m[2], self.home_m[2] - self.p("RTL_RETURN_ALT"))
        self._hold = (self.est.position_m.copy(), self.est.yaw_rad)
        return CommandReply(_R.ACCEPTED)

    def set_mode(self, now_s: float, mode: FlightMode) -> CommandReply:
        self.now_s = now_s
        self._takeoff_alt_m = None
        if mode == self.mode:
            return CommandReply(_R.ACCEPTED)
        if mode not in SUPPORTED:
            return CommandReply(_R.UNSUPPORTED, f"Mode {mode.name} is not simulated")
        if mode == FlightMode.TAKEOFF:
            return self.takeoff(now_s)
        if mode == FlightMode.LAND:
            return self.land(now_s)
        if mode == FlightMode.RETURN:
            return self.return_to_launch(now_s)
        if mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            return CommandReply(_R.TEMPORARILY_REJECTED,
                                "Switching to Offboard rejected: no recent offboard setpoints")
        self._switch(mode, "command")
        return CommandReply(_R.ACCEPTED)

    def offboard_setpoint(self, now_s: float, setpoint: OffboardSetpoint) -> None:
        """Store the newest setpoint; a BODY_NED position is an offset from where we are now."""
        self._sp, self._sp_time_s = setpoint, now_s
        self._sp_position_m = None
        if setpoint.position_m is not None:
            p = np.asarray(setpoint.position_m, dtype=float)
            if setpoint.frame == SetpointFrame.BODY_NED and self.est is not None:
                p = self.est.position_m + rot_z(self.est.yaw_rad) @ p
            self._sp_position_m = p

    def heartbeat(self, now_s: float) -> None:
        """A HEARTBEAT from a ground station or companion computer (the data link is alive)."""
        self._heartbeat_s = now_s
        if self._datalink_lost:
            self._datalink_lost = False
            self._event("datalink", lost=False)

    def _offboard_fresh(self) -> bool:
        return self._sp is not None and self.now_s - self._sp_time_s <= self.cfg.offboard_fresh_s

    # --- the periodic part ---------------------------------------------------------------

    def update(self, now_s: float, est: OdometryEstimate, thrust_n: float,
               battery_pct: float) -> ControlTarget | None:
        """Advance to ``now_s``; the cascade's target, or None when disarmed (motors off)."""
        self.now_s, self.est, self.battery_pct = now_s, est, battery_pct
        if self._ground_z is None:
            self._ground_z = float(est.position_m[2])
        self._detect_land(thrust_n / self.hover_thrust_n)
        self._auto_disarm()
        self._battery_failsafe(battery_pct)
        self._offboard_loss()
        self._datalink_loss()
        if not self.armed:
            return None
        if self.on_ground and self.mode not in (FlightMode.TAKEOFF, FlightMode.OFFBOARD):
            return ControlTarget(idle=True)
        return getattr(self, f"_target_{self.mode.name.lower()}")(est)

    def _detect_land(self, thrust_ratio: float) -> None:
        e = self.est
        if self.on_ground:
            if self.armed and (self._ground_z - e.position_m[2] > AIRBORNE_HEIGHT_M
                               or -e.velocity_m_s[2] > LIFTOFF_VZ_M_S):
                self.on_ground, self._flown, self._still_since = False, True, None
            return
        still = (abs(e.velocity_m_s[2]) < LAND_MAX_VZ_M_S and math.hypot(*e.velocity_m_s[:2]) < LAND_MAX_VXY_M_S
                 and thrust_ratio < LAND_MAX_THRUST_RATIO)
        if not still:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = self.now_s
        elif self.now_s - self._still_since >= LAND_DETECT_S:
            self.on_ground, self._landed_at_s = True, self.now_s
            self._ground_z = float(e.position_m[2])
            self._event("landed", position_m=np.round(e.position_m, 3).tolist())

    def _auto_disarm(self) -> None:
        if not (self.armed and self.on_ground):
            return
        if self._flown and self.now_s - self._landed_at_s >= self.p("COM_DISARM_LAND"):
            self.disarm(self.now_s, reason="landed")
        elif not self._flown and self.now_s - self._armed_at_s >= self.p("COM_DISARM_PRFLT"):
            self.disarm(self.now_s, reason="no takeoff after arming")

    def _battery_failsafe(self, pct: float) -> None:
        level = ("critical" if pct <= 100 * self.p("BAT_CRIT_THR") else
                 "low" if pct <= 100 * self.p("BAT_LOW_THR") else "ok")
        order = ("ok", "low", "critical")
        if order.index(level) <= order.index(self._battery_level):
            return
        self._battery_level = level
        self._event("battery", level=level, remaining_pct=round(pct, 2))
        if not self.armed or self.on_ground:
            return
        if level == "critical" and self.mode != FlightMode.LAND:
            self._event("failsafe", reason="battery_critical", action="land")
            self._switch(FlightMode.LAND, "battery critical")
            self._enter_land()
        elif level == "low" and self.mode not in (FlightMode.LAND, FlightMode.RETURN):
            self._event("failsafe", reason="battery_low", action="return")
            self.return_to_launch(self.now_s, reason="battery low")

    def _offboard_loss(self) -> None:
        if self.mode != FlightMode.OFFBOARD:
            return
        silent_s = self.now_s - self._sp_time_s
        if silent_s <= self.p("COM_OF_LOSS_T"):
            return
        if not self.armed:  # failsafes act only in flight; Offboard is just no longer available
            self._switch(FlightMode.HOLD, "offboard setpoints stopped")
            return
        action = OBL_ACTIONS[self.p("COM_OBL_RC_ACT")]
        self._event("failsafe", reason="offboard_loss", action=action, silent_s=round(silent_s, 3))
        self._failsafe(action, "offboard loss")

    def _datalink_loss(self) -> None:
        if self._heartbeat_s is None or self._datalink_lost:
            return
        silent_s = self.now_s - self._heartbeat_s
        if silent_s <= self.p("COM_DL_LOSS_T"):
            return
        self._datalink_lost = True
        action = DLL_ACTIONS[self.p("NAV_DLL_ACT")]
        self._event("datalink", lost=True, silent_s=round(silent_s, 3))
        if not self.armed or self.on_ground or action == "none":
            return
        if self.mode in (FlightMode.LAND, FlightMode.RETURN) and action != "hold":
            return  # already coming down
        self._event("failsafe", reason="datalink_loss", action=action, silent_s=round(silent_s, 3))
        self._failsafe(action, "data link loss")

    def _failsafe(self, action: str, why: str) -> None:
        """A failsafe's action: return (when a home is known), land, else hold."""
        if action == "return" and self.home_m is not None:
            self.return_to_launch(self.now_s, reason=why)
        elif action == "land":
            self._switch(FlightMode.LAND, why)
            self._enter_land()
        else:
            self._switch(FlightMode.HOLD, why)
