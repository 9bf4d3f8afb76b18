"""The states of the inspection (Algorithm 1) as a table, and the side-visit order.

Each :class:`StateSpec` names its timeout, the next state on success, on
failure and on timeout, the action sent once on entry, whether the vehicle
must be in offboard while in it, and an entry condition (when false the state
is skipped to its ``on_skip`` target, by default its ``on_success``). Targets in capitals are states; the
pseudo-targets below are resolved by the machine from its progress:

- ``NEXT``: the next part of the current side (PART_IBVS), else the next side
  in the route (SIDE_PBVS), else DONE.
- ``SKIP_PART``: log the part as skipped, then REVERSE_PBVS.
- ``SKIP_SIDE``: log the side's remaining parts as skipped, then the next side.
- ``RETRY_STEREO``: STEREO_INIT with the next baseline, else ABORT.
- ``RESUME``: back to the state that PERCEPTION_LOST interrupted.
- ``AFTER_TIMEOUT``: the ``on_timeout`` of the state that timed out (TIMEOUT hovers first).
- ``LANDING``: LAND or RETURN, from the mission's landing behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .observation import Action
from .plan import MissionConfig, MissionPlan

NEXT, SKIP_PART, SKIP_SIDE, RETRY_STEREO = "NEXT", "SKIP_PART", "SKIP_SIDE", "RETRY_STEREO"
RESUME, AFTER_TIMEOUT, LANDING = "RESUME", "AFTER_TIMEOUT", "LANDING"
PSEUDO_TARGETS = (NEXT, SKIP_PART, SKIP_SIDE, RETRY_STEREO, RESUME, AFTER_TIMEOUT, LANDING)
TERMINAL = ("LAND", "RETURN")


@dataclass(frozen=True)
class StateSpec:
    name: str
    timeout_s: float | None
    on_success: str | None
    on_failure: str | None = None
    on_timeout: str | None = None
    entry_action: Action = Action.NONE
    offboard: bool = True  # the vehicle must be in offboard (else: abort)
    streams: bool | None = None  # outputs a velocity command every tick (None: as ``offboard``)
    # Evaluated on entry with the machine; False skips the state to ``on_skip`` (default on_success).
    entry: Callable[[object], bool] | None = None
    on_skip: str | None = None
    doc: str = ""

    @property
    def commands(self) -> bool:
        return self.offboard if self.streams is None else self.streams


def _side_has_vantage(machine) -> bool:
    return machine.side in machine.car.induction.vantage_T_world_cam


def _side_ibvs_applies(machine) -> bool:
    side = machine.plan.side(machine.side)
    return machine.cfg.side_ibvs.enabled and side.car_mask_target is not None and bool(side.parts)


def build_state_table(cfg: MissionConfig) -> dict[str, StateSpec]:
    """The state table with this mission's timeouts (Algorithm 1 plus the failure states)."""
    specs = [
        StateSpec("TAKEOFF", cfg.takeoff.timeout_s, "OFFBOARD_START", None, "ABORT",
                  Action.TAKEOFF, offboard=False, doc="in the air at the mission altitude"),
        StateSpec("OFFBOARD_START", cfg.offboard.timeout_s, "STEREO_INIT", None, "ABORT",
                  Action.START_OFFBOARD, offboard=False, streams=True,
                  doc="autopilot reports offboard (hover setpoints stream from entry on)"),
        StateSpec("STEREO_INIT", cfg.stereo.timeout_s, "POSE_INDUCTION", RETRY_STEREO, RETRY_STEREO,
                  doc="two views a baseline apart share enough confident keypoints (sec. 5.3)"),
        # Computed within one tick, so it has no timeout.
        StateSpec("POSE_INDUCTION", None, "SIDE_PBVS", RETRY_STEREO,
                  doc="triangulated points induce the vantage poses (sec. 5.4, eq. 2)"),
        StateSpec("SIDE_PBVS", cfg.side_pbvs.timeout_s, "SIDE_IBVS", None, SKIP_SIDE,
                  entry=_side_has_vantage, on_skip=SKIP_SIDE,
                  doc="through the corner waypoints to the side's vantage (sec. 6, eq. 3-4)"),
        StateSpec("SIDE_IBVS", cfg.side_ibvs.timeout_s, NEXT, NEXT, NEXT, entry=_side_ibvs_applies,
                  doc="whole-car mask moments at the template's desired ones (sec. 6.1)"),
        StateSpec("PART_IBVS", cfg.part_ibvs.timeout_s, "CAPTURE", "PERCEPTION_LOST", SKIP_PART,
                  doc="part centroid and area at [0, 0, A*] (sec. 7.2, eq. 11-13)"),
        StateSpec("CAPTURE", cfg.capture.timeout_s, "REVERSE_PBVS", None, "REVERSE_PBVS",
                  Action.CAPTURE, doc="hovered hold_s after asking for the picture"),
        StateSpec("REVERSE_PBVS", cfg.reverse_pbvs.timeout_s, NEXT, None, NEXT,
                  doc="back at the side's vantage (sec. 7.3)"),
        StateSpec("PERCEPTION_LOST", cfg.perception_lost.timeout_s, RESUME, SKIP_PART, SKIP_PART,
                  doc="target seen again, or backed off to the vantage for a retry"),
        StateSpec("TIMEOUT", None, AFTER_TIMEOUT, doc="hovered timeout.hover_s"),
        StateSpec("DONE", None, LANDING, doc="every part captured or skipped"),
        StateSpec("ABORT", None, "LAND", entry_action=Action.HOLD, offboard=False,
                  doc="held abort.hold_s (operator, battery, link or offboard lost)"),
        StateSpec("LAND", None, None, entry_action=Action.LAND, offboard=False, doc="terminal"),
        StateSpec("RETURN", None, None, entry_action=Action.RETURN, offboard=False, doc="terminal"),
    ]
    table = {s.name: s for s in specs}
    for s in specs:
        for target in (s.on_success, s.on_failure, s.on_timeout, s.on_skip):
            if target is not None and target not in table and target not in PSEUDO_TARGETS:
                raise ValueError(f"state {s.name}: unknown target {target!r}")
    return table


# --- side identification and visiting order ------------------------------------------------


def bearing_in_car_rad(induction, point_world) -> float:
    """Bearing of a world point around the car centre, in the car frame (0 = ahead, +pi/2 = right)."""
    p = induction.T_world_template.inverse().apply(np.asarray(point_world, dtype=float))
    return float(np.arctan2(p[1], p[0]))


def identify_side(induction, camera_position_world, sides: tuple[str, ...]) -> str:
    """The side whose induced vantage lies at the bearing nearest to the camera's (sec. 6)."""
    here = bearing_in_car_rad(induction, camera_position_world)
    best, best_err = None, np.inf
    for side in sides:
        T = induction.vantage_T_world_cam.get(side)
        if T is None:
            continue
        err = abs(np.angle(np.exp(1j * (bearing_in_car_rad(induction, T.t) - here))))
        if err < best_err:
            best, best_err = side, err
    if best is None:
        raise ValueError("the induction has no vantage pose for any side of the plan")
    return best


def side_route(plan: MissionPlan, start: str) -> list[str]:
    """Sides to fly through from ``start``, adjacent steps only, ending at the last side with parts.

    Both directions around the ring are tried; the one that reaches every side
    with parts in fewer steps wins (ties: ring order). The route begins with
    ``start`` and passes through sides without parts as plain waypoints.
    """
    names = plan.side_names
    n, i0 = len(names), names.index(start)
    wanted = {s.name for s in plan.sides if s.parts}
    best: list[str] | None = None
    for step in (1, -1):
        route = [names[(i0 + step * k) % n] for k in range(n)]
        last = max((k for k, s in enumerate(route) if s in wanted), default=0)
        route = route[:last + 1]
        if best is None or len(route) < len(best):
            best = route
    return best
