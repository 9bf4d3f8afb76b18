"""The inspection mission: a deterministic state machine over observations (Algorithm 1).

``Mission(plan, cfg, camera, controllers).step(obs) -> MissionOutput``. One
state ticks per step; its behaviour (mission/behaviours.py) returns a command
and, when it is finished, "success" or "failure"; this module applies the
state table (mission/states.py): timeouts, entry conditions, entry actions,
pseudo-targets, and the abort checks that pre-empt every flying state
(operator abort, low battery, link lost, offboard lost). Time comes only from
``obs.time_s``; randomness only from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from control.geometry import PinholeCamera
from control.types import VelocityBodyFrd

from .behaviours import Behaviours
from .car_estimate import CarEstimate
from .controllers import Controllers, saturate
from .jobs import Jobs, shared_thread_jobs
from .observation import Action, MissionEvent, MissionOutput, Observation
from .plan import MissionConfig, MissionPlan
from .states import (AFTER_TIMEOUT, LANDING, NEXT, RESUME, RETRY_STEREO, SKIP_PART, SKIP_SIDE,
                     TERMINAL, build_state_table)

MAX_CHAINED_TRANSITIONS = 16


@dataclass
class Progress:
    """Where the mission is in its plan (mutable, internal)."""

    stereo_attempt: int = 0
    route: list[str] = field(default_factory=list)
    route_index: int = -1
    part_index: int = -1
    retries: dict[str, int] = field(default_factory=dict)
    captured: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


class Mission(Behaviours):
    """The hierarchical inspection as a pure state machine; see mission/states.py for the table."""

    def __init__(self, plan: MissionPlan, cfg: MissionConfig, camera: PinholeCamera,
                 controllers: Controllers, seed: int = 0, jobs: Jobs | None = None):
        if plan.category is None:
            raise ValueError("Mission: the plan has no category (load it with load_mission)")
        self.plan, self.cfg, self.camera, self.ctl = plan, cfg, camera, controllers
        self.rng = np.random.default_rng(seed)
        self.table = build_state_table(cfg)
        self.state: str | None = None
        self.entered_s = 0.0
        self.scratch: dict = {}  # per-state working data, cleared on entry
        self.progress = Progress()
        # where the re-estimation is computed (mission/jobs.py): never changes what the mission does
        self.car = CarEstimate(plan, cfg, controllers, camera, self.rng, self._emit,
                               shared_thread_jobs() if jobs is None else jobs)
        self.ticks = 0  # steps so far: the clock of the background jobs (mission/jobs.py)
        self.last_frame_index: int | None = None
        self.previous_state: str | None = None
        self.interrupted: str | None = None  # state PERCEPTION_LOST resumes
        self.stereo_views: tuple[dict, dict] | None = None  # (view a, view b) of STEREO_INIT
        self.last_part_measurement = None  # MaskMeasurement at PART_IBVS convergence
        self.part_tracker = None  # the current part's PartTracker (mission/part_track.py), kept through PERCEPTION_LOST
        self.scratch_error: float | None = None
        self.scratch_servo: dict | None = None
        self.timed_out: str | None = None  # state whose timeout TIMEOUT is handling
        self.link_lost_since: float | None = None
        self.abort_reason: str | None = None
        self.guarding: str | None = None  # why commands are held back now (link down, no new frame)
        self.newest_frame: tuple[int, float] | None = None  # (frame index, when the mission first had it)
        self.last_pose: tuple[float, np.ndarray] | None = None  # (time, position) of the last finite odometry
        self.now_s = 0.0
        self._events: list[MissionEvent] = []
        self._action = Action.NONE

    # --- public ----------------------------------------------------------------------------

    @property
    def side(self) -> str | None:
        p = self.progress
        return p.route[p.route_index] if 0 <= p.route_index < len(p.route) else None

    @property
    def part(self) -> str | None:
        side = self.side
        if side is None:
            return None
        parts = self.plan.side(side).parts
        i = self.progress.part_index
        return parts[i].name if 0 <= i < len(parts) else None

    def step(self, obs: Observation) -> MissionOutput:
        """Advance the mission by one observation."""
        if self.state is not None and obs.time_s < self.now_s:
            raise ValueError(f"Mission.step: time went back from {self.now_s} s to {obs.time_s} s")
        self._events, self._action, self.now_s = [], Action.NONE, obs.time_s
        self.ticks += 1
        self.car.take_due(self.ticks, obs.time_s)  # the re-estimation started JOB_DELAY_TICKS steps ago
        self.scratch_error = self.scratch_servo = None
        d = obs.detections
        if d is not None and (self.newest_frame is None or d.frame_index != self.newest_frame[0]):
            self.newest_frame = (d.frame_index, obs.time_s)
        started = self.state is None
        if started:  # the first state's entry action goes out alone; it ticks from the next step
            self._enter("TAKEOFF", obs)
        command = None
        if not self._check_abort(obs) and not started:
            spec = self.table[self.state]
            if spec.timeout_s is not None and obs.time_s - self.entered_s >= spec.timeout_s:
                self.timed_out = self.state
                self._emit("timeout", timeout_s=spec.timeout_s)
                self._go("TIMEOUT", obs)
            else:
                command, outcome = getattr(self, f"tick_{self.state.lower()}")(obs)
                if outcome is not None:
                    self._go(spec.on_success if outcome == "success" else spec.on_failure, obs)
                    command = None
        spec = self.table[self.state]
        if command is None and spec.commands:
            command = VelocityBodyFrd.zero()
        if command is not None and spec.commands:
            command = self._guard(command, obs)
        if command is not None:
            command = saturate(command, self.cfg.speeds)
        finished = self.state in TERMINAL and not obs.vehicle.in_air
        hull = self.car.hull_world()
        return MissionOutput(command, self._action, self._events, self.state, self.part,
                             self.scratch_error, hull, finished, obs.time_s, self.scratch_servo,
                             self.car.last_taken_tick == self.ticks)

    # --- transitions -----------------------------------------------------------------------

    def _emit(self, kind: str, part: str | None = None, **data) -> None:
        self._events.append(MissionEvent(self.now_s, kind, self.state or "", part, data))

    def _enter(self, name: str, obs: Observation) -> None:
        for _ in range(MAX_CHAINED_TRANSITIONS):
            previous, self.state = self.state, name
            self.entered_s, self.scratch = obs.time_s, {}
            spec = self.table[name]
            if spec.entry is not None and not spec.entry(self):
                self._emit("state_skipped", part=self.part, previous=previous)
                name = self._resolve(spec.on_skip or spec.on_success, obs)
                continue
            self.previous_state = previous
            self._emit("state", part=self.part, previous=previous)
            if spec.entry_action is not Action.NONE:
                self._action = spec.entry_action
            getattr(self, f"enter_{name.lower()}", lambda o: None)(obs)
            return
        raise RuntimeError(f"more than {MAX_CHAINED_TRANSITIONS} skipped states in a row")

    def _go(self, target: str | None, obs: Observation) -> None:
        if target is None:
            raise RuntimeError(f"state {self.state} has no transition for this outcome")
        self._enter(self._resolve(target, obs), obs)

    def _resolve(self, target: str, obs: Observation) -> str:
        """A state name for a target of the table (pseudo-targets: see mission/states.py)."""
        p = self.progress
        if target == NEXT:
            return self._next_part_or_side()
        if target == SKIP_PART:
            self._skip(self.part, "part")
            return "REVERSE_PBVS"
        if target == SKIP_SIDE:
            side = self.plan.side(self.side)
            for part in side.parts[max(p.part_index, 0):]:
                self._skip(part.name, "side")
            p.part_index = len(side.parts)
            return self._next_part_or_side()
        if target == RETRY_STEREO:
            p.stereo_attempt += 1
            if p.stereo_attempt < len(self.cfg.stereo.baselines_m):
                return "STEREO_INIT"
            self.abort_reason = "stereo initialisation failed with every baseline"
            return "ABORT"
        if target == RESUME:
            return self.interrupted or "PART_IBVS"
        if target == AFTER_TIMEOUT:
            origin = self.table[self.timed_out or "ABORT"]
            if origin.on_timeout == "ABORT":
                self.abort_reason = f"timeout in {origin.name}"
            return self._resolve(origin.on_timeout or "ABORT", obs)
        if target == LANDING:
            return "RETURN" if self.cfg.landing.behaviour == "return" else "LAND"
        return target

    def _next_part_or_side(self) -> str:
        p = self.progress
        if self.side is not None and p.part_index + 1 < len(self.plan.side(self.side).parts):
            p.part_index += 1
            return "PART_IBVS"
        if p.route_index + 1 < len(p.route):
            p.route_index += 1
            p.part_index = -1
            return "SIDE_PBVS"
        return "DONE"

    def _skip(self, part: str | None, why: str) -> None:
        if part is not None and part not in self.progress.skipped:
            self.progress.skipped.append(part)
            self._emit("part_skipped", part=part, reason=why)

    def _needs_offboard(self) -> bool:
        """TIMEOUT hovers in whatever mode the state that timed out was flown in."""
        name = self.timed_out if self.state == "TIMEOUT" else self.state
        return self.table[name].offboard

    # --- safety pre-emption ----------------------------------------------------------------

    def _guard(self, command: VelocityBodyFrd, obs: Observation) -> VelocityBodyFrd:
        """While the link is down (its telemetry is stale, until the abort): hover. While no new perception
        result came for ``abort.frame_gap_s``, or the newest sees no car: the command without its horizontal
        part toward the car's estimated centre (backing off and turning go on; before the induction:
        hover). An event on change."""
        gap = None if self.newest_frame is None else obs.time_s - self.newest_frame[1]
        d = obs.detections
        why = ("link down" if not obs.vehicle.link_ok else
               "no new frame" if gap is None or gap > self.cfg.abort.frame_gap_s else
               "no car in view" if d is not None and not np.any(d.instance_labels) else None)
        if why != self.guarding:
            self._emit("guard", reason=why or "cleared", **({} if gap is None else {"frame_age_s": round(gap, 3)}))
            self.guarding = why
        if why is None:
            return command
        p = obs.pose.position_m
        if why == "link down" or self.car.induction is None or not np.all(np.isfinite(p)):
            return VelocityBodyFrd.zero()
        to_car = (self.car.induction.T_world_template.t - p)[:2]
        dist = float(np.linalg.norm(to_car))
        v = command.to_ned(obs.pose.yaw_rad)
        toward = float(v[:2] @ to_car) / dist if dist > 1e-6 else 0.0
        if toward > 0.0:
            v[:2] -= toward * to_car / dist
        return VelocityBodyFrd.from_ned(v, obs.pose.yaw_rad, command.yaw_rate_rad_s)

    def _odometry_jump(self, obs: Observation) -> float | None:
        """How far the odometry jumped since its last finite pose (None: no jump)."""
        p = obs.pose.position_m
        if not np.all(np.isfinite(p)):
            return None
        last, self.last_pose = self.last_pose, (obs.time_s, p.copy())
        if last is None:
            return None
        moved = float(np.linalg.norm(p - last[1]))
        s = self.cfg.speeds
        allowed = self.cfg.abort.odometry_jump_m + 2.0 * max(s.max_xy_m_s, s.max_z_m_s) * (obs.time_s - last[0])
        return moved if moved > allowed else None

    def _check_abort(self, obs: Observation) -> bool:
        """Go to ABORT (and say why) on operator abort, low battery, link or offboard loss."""
        if self.state in ("ABORT",) + TERMINAL:
            return False
        v, reason = obs.vehicle, None
        jump = self._odometry_jump(obs)
        if v.link_ok:
            self.link_lost_since = None
        elif self.link_lost_since is None:
            self.link_lost_since = obs.time_s
        if v.operator_abort:
            reason = "operator abort"
        elif jump is not None and v.in_air and self.table[self.state].commands:  # where it steers on odometry
            reason = f"odometry jumped {jump:.1f} m"
        elif v.battery_pct < self.cfg.abort.low_battery_pct:
            reason = f"battery {v.battery_pct:.0f} % < {self.cfg.abort.low_battery_pct:.0f} %"
        elif (self.link_lost_since is not None
              and obs.time_s - self.link_lost_since >= self.cfg.abort.link_lost_s):
            reason = f"link lost for {obs.time_s - self.link_lost_since:.1f} s"
        elif self._needs_offboard() and not v.offboard_active:
            reason = "vehicle left offboard"
        if reason is None:
            return False
        self.abort_reason = reason
        self._go("ABORT", obs)
        return True
