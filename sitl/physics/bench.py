"""``mavinspect sim bench``: real-time factor of physics + rendering at the camera rate.

Flies a short scripted flight in lockstep (arm, take off, orbit the car on
body-velocity setpoints) and times physics/control and rendering separately.
A real-time factor above 1 means the simulator runs faster than the wall clock.
"""

from __future__ import annotations

import math
import time

from config import SimConfig

from sitl.types import FlightMode, OffboardSetpoint, SetpointFrame


def run_bench(sim_cfg: SimConfig, car: str = "sedan", seconds: float = 10.0, seed: int = 0) -> dict:
    from sitl.physics.world import SimWorld

    world = SimWorld(sim_cfg, car, (-7.0, 0.0, 0.0), seed=seed)
    port = world.port
    port.arm(0.0)
    port.takeoff(0.0)
    orbit = OffboardSetpoint(SetpointFrame.BODY_NED, velocity_m_s=(0.0, 1.0, 0.0),
                             yaw_rate_rad_s=-1.0 / 7.0)  # circle of radius 7 m around the car
    offboard = False
    frames = 0
    wall0 = time.perf_counter()
    while world.time_s < seconds:
        t = world.time_s
        if t > 4.0:
            port.offboard_setpoint(t, orbit)
            if not offboard:
                offboard = port.set_mode(t, FlightMode.OFFBOARD).ok
        world.step()
        frames += len(world.poll_frames())
    wall = time.perf_counter() - wall0
    physics_s = wall - world.render_time_s
    render_s = world.render_time_s
    return {
        "simulated_s": round(world.time_s, 3),
        "wall_s": round(wall, 3),
        "real_time_factor": round(world.time_s / wall, 2),
        "physics_control_ms_per_sim_s": round(1000 * physics_s / world.time_s, 1),
        "render_ms_per_frame": round(1000 * render_s / max(frames, 1), 2),
        "frames": frames,
        "camera": f"{sim_cfg.camera.width_px}x{sim_cfg.camera.height_px} @ {sim_cfg.camera.rate_hz:g} Hz",
        "collisions": world.collision_count,
        "offboard": offboard,
        "altitude_m": round(-float(world.vehicle.truth().position_m[2]), 2),
    }


def bench_main(car: str, seconds: float, seed: int, sim_cfg: SimConfig, video_source_factory=None,
               video_seconds: float = 3.0) -> int:
    """Print the real-time factor, and the video stream's latency when a reader is given."""
    if not (seconds > 0 and math.isfinite(seconds)):
        raise ValueError(f"--seconds must be positive, got {seconds}")
    r = run_bench(sim_cfg, car, seconds, seed)
    print(f"simulated {r['simulated_s']} s in {r['wall_s']} s wall: real-time factor {r['real_time_factor']}x")
    print(f"  physics + autopilot: {r['physics_control_ms_per_sim_s']} ms per simulated second")
    print(f"  rendering: {r['render_ms_per_frame']} ms per frame, {r['frames']} frames at {r['camera']}")
    print(f"  flight: offboard {'on' if r['offboard'] else 'OFF'}, altitude {r['altitude_m']} m, "
          f"collisions {r['collisions']}")
    if video_source_factory is not None and video_seconds > 0:
        from sitl.video.video_latency import measure_stream_latency

        c = sim_cfg.camera
        v = measure_stream_latency(video_seconds, c.width_px, c.height_px, c.rate_hz,
                                   sim_cfg.video.jpeg_quality, source_factory=video_source_factory)
        print(f"video stream (MJPEG over HTTP, loopback, {c.width_px}x{c.height_px} @ {c.rate_hz:g} Hz): "
              f"latency median {v['median_ms']:.1f} ms, p90 {v['p90_ms']:.1f} ms, "
              f"{v['frames_received']}/{v['frames_published']} frames, in order: {v['in_order']}")
    return 0 if r["real_time_factor"] >= 1.0 else 1

