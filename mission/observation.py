"""What the mission is given each tick, and what it gives back.

The mission is a pure function of a stream of :class:`Observation`: no clock
(``time_s`` is the caller's), no network, no simulator. Each tick yields a
:class:`MissionOutput`: a velocity command for the setpoint streamer (None when
the autopilot flies by itself: takeoff, hold, land), a one-shot action for the
vehicle link, and the events of the tick for the run log.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.geometry import PinholeCamera
from control.types import PoseNed, VelocityBodyFrd
from perception.types import Detections


@dataclass(frozen=True)
class VehicleStatus:
    armed: bool = False
    in_air: bool = False
    offboard_active: bool = False
    battery_pct: float = 100.0
    link_ok: bool = True
    operator_abort: bool = False


@dataclass(frozen=True, eq=False)
class Observation:
    """One tick: odometry now, the newest detections and the odometry at their capture time.

    The runner keeps a short pose history and looks up ``pose_at_capture`` at
    ``detections.stamp_s`` (docs/design.md "Pitfalls": frames arrive late). The same
    detections may be passed on several ticks; the mission uses each frame once.
    """

    time_s: float
    pose: PoseNed
    detections: Detections | None = None
    pose_at_capture: PoseNed | None = None
    vehicle: VehicleStatus = field(default_factory=VehicleStatus)

    def __post_init__(self):
        if self.detections is not None and self.pose_at_capture is None:
            raise ValueError("Observation: detections need pose_at_capture (odometry at stamp_s)")


class Action(enum.Enum):
    """A one-shot request to the vehicle link, emitted on the tick a state is entered."""

    NONE = "none"
    TAKEOFF = "takeoff"  # arm if needed, then take off to the mission's altitude
    START_OFFBOARD = "start_offboard"  # stream the (zero) command, then switch to offboard
    CAPTURE = "capture"  # save the current frame, its masks and metadata
    HOLD = "hold"  # leave offboard, autopilot position hold
    LAND = "land"
    RETURN = "return"  # return to launch


@dataclass(frozen=True)
class MissionEvent:
    time_s: float
    kind: str  # e.g. "state", "part_captured", "part_skipped", "abort"
    state: str
    part: str | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"time_s": self.time_s, "kind": self.kind, "state": self.state,
                "part": self.part, **self.data}


@dataclass(frozen=True, eq=False)
class MissionOutput:
    command: VelocityBodyFrd | None
    action: Action
    events: list[MissionEvent]
    state: str
    part: str | None = None
    feature_error: float | None = None
    # The current hull estimate for the safety filter (None before pose induction).
    hull_world_m: np.ndarray | None = None
    finished: bool = False  # in a terminal state and on the ground
    time_s: float = 0.0  # the observation's time
    # An image servo's (Side-/Part-IBVS) measurement on its newest frame: area and centroid against their
    # bands, whether it counted toward convergence (mission/behaviours.py ``_servo_mask``); else None.
    servo: dict | None = None
    # Whether this step took a re-estimation job (mission/jobs.py; logged so that a replay takes it there).
    job_taken: bool = False


# --- mask measurements (for convergence tests; the control laws have their own features) -----


@dataclass(frozen=True)
class MaskMeasurement:
    """Centroid and area of a mask: normalised coordinates, percent of image, pixels."""

    x_g: float
    y_g: float
    area_pct: float
    pixels: int
    centroid_offset_pct: float  # max(|u - cx| / (W/2), |v - cy| / (H/2)) * 100

    @staticmethod
    def of(mask: np.ndarray, camera: PinholeCamera) -> "MaskMeasurement | None":
        """Moments of a boolean mask (None if empty); centroid offset as docs/design.md's evaluation."""
        v, u = np.nonzero(mask)
        if u.size == 0:
            return None
        u_g, v_g = float(u.mean()), float(v.mean())
        h, w = mask.shape
        offset = max(abs(u_g - camera.cx) / (w / 2.0), abs(v_g - camera.cy) / (h / 2.0))
        return MaskMeasurement((u_g - camera.cx) / camera.fx, (v_g - camera.cy) / camera.fy,
                               100.0 * u.size / (w * h), int(u.size), 100.0 * offset)

    def offset_from_pct(self, x_g: float, y_g: float, camera: PinholeCamera) -> float:
        """Centroid offset from a desired normalised centroid, in % of the half-image."""
        du = abs(self.x_g - x_g) * camera.fx / (camera.width_px / 2.0)
        dv = abs(self.y_g - y_g) * camera.fy / (camera.height_px / 2.0)
        return 100.0 * max(du, dv)

    def area_error_pct_of_desired(self, area_pct: float) -> float:
        """|A - A*| as a percentage of A*."""
        return 100.0 * abs(self.area_pct - area_pct) / area_pct
