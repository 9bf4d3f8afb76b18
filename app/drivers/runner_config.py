"""The real-time runner's settings (``RunnerConfig``): its rates, timeouts and limits.

They are their own module because three places read them: the runner (app/drivers/runner.py), the lockstep
driver's copy of its emergency path (app/drivers/lockstep_emergency.py: the same timeouts, so a lockstep flight
meets those faults as a real-time one does) and the ``runner`` section of ``mavinspect fly``'s YAML
(app/cli/fly_config.py); none of those needs the runner itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from app.drivers.setpoints import SETPOINT_HZ, WATCHDOG_S
from app.drivers.tick_core import KEEP_FRAMES, TICK_HZ


@dataclass(frozen=True)
class RunnerConfig:
    tick_hz: float = TICK_HZ
    setpoint_hz: float = SETPOINT_HZ  # >= 20 Hz, on its own timer (app/drivers/setpoints.py)
    watchdog_s: float = WATCHDOG_S  # the mission's command older than this -> zero velocity
    watch_hz: float = 50.0  # telemetry sampling into the pose history
    link_end_s: float = 3.0  # telemetry silent this long -> the runner lands and ends
    stall_s: float = 2.0  # one mission step longer than this -> the runner lands and ends
    max_duration_s: float = 900.0
    hover_s: float = 1.0  # emergency: hover this long before landing
    land_timeout_s: float = 40.0
    command_timeout_s: float = 5.0
    keep_frames: int = KEEP_FRAMES  # recent frames kept for captures
    record_video: bool = True
    video_fps: float = 30.0  # frame rate written into video.avi (the camera's)
    video_latency_s: float = 0.0  # known capture-to-send delay of the camera (the simulator's camera.latency_s)
    perception_delay_s: float = 0.0  # a latency to simulate: results reach the mission this long after the
    #   frame's nominal arrival (capture + video_latency_s), as in lockstep (the oracle's latency_s)
    max_frame_late_s: float = 0.35  # a frame this much later than the stream's fastest of the last 10 s
    #   is not perceived (camera + perception latency budget: 0.25 s; docs/faults.md)
    perception_hang_s: float = 5.0  # the worker on one frame this long -> the runner lands and ends
    takeoff_wait_s: float = 30.0  # the take-off waits at most this long for a video frame and a perception
    #   result; without both it is refused (never armed): a drone does not leave the ground blind
