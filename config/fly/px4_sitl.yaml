# `mavinspect fly --config config/fly/px4_sitl.yaml`: the inspection against a real PX4 SITL with its SIH
# quadrotor (no camera of its own), `mavinspect sim follow` rendering the car from the pose PX4 reports:
#
#   ../shared/autopilots/px4-sih/run --workdir /tmp/px4 --wait 60        # PX4, ready in ~5 s
#   python -m app.cli sim follow --mavlink udpin:0.0.0.0:14550 --car sedan --car-at 7,0,0 --video-port 8554
#   python -m app.cli fly --connect udpin://0.0.0.0:14540 --video http://127.0.0.1:8554/video --mjpeg \
#       --config config/fly/px4_sitl.yaml                                 # Ctrl-C: hover, Hold, land
#   kill "$(cat /tmp/px4/px4.pid)"
#
# A partial file would do (keys left out keep mavinspect fly's defaults, app/cli/fly_config.py FlyConfig);
# every key that matters here is spelled out. tests/unit/test_config.py loads every file in config/fly/,
# tests/e2e/test_px4_sitl.py flies this one.

# The camera `sim follow` renders: config/sim.yaml's (follow takes the same --config). A real drone puts
# its own intrinsics here, or `calibration_file:` (an OpenCV calibration YAML).
camera:
  width_px: 640
  height_px: 480
  fx_px: 320.0
  fy_px: 320.0
  cx_px: 320.0
  cy_px: 240.0
  rate_hz: 30.0
  latency_s: 0.04
  tilt_deg: 20.0            # down from level, on a roll/pitch-stabilised mount
  mount: stabilised
  position_body_m: [0.12, 0.0, 0.03]

# null: config/missions/car_inspection.yaml. Its take-off altitude (2.5 m) is SIH's MIS_TAKEOFF_ALT, and
# its low-battery abort (20 %) lies below the 50 % that SIH's simulated battery drains to and stays at.
mission_file: null

# The simulator's measured margins (app/sim/safety_margins.py, the lockstep's CNN flights; also mavinspect fly's
# defaults, spelled out here). control/safety.py SafetyConfig's own defaults (min_clearance_m 1.0 from a drone
# of radius 0) keep the drone's centre 1 m off the hull estimate, where no headlight or mirror reaches its
# target area, and still let a 0.3 m drone touch a car whose hull the CNN estimated short (a PX4 SIH flight
# with them: `sim follow` saw a collision 0.13 m deep). `mavinspect fly` refuses margins wider than the
# mission's closest planned approach (app/cli/fly_config.py: 0.57 m here, radius + clearance 0.55 m).
safety:
  drone_radius_m: 0.3       # the collision sphere `sim follow` checks (config/sim.yaml drone.radius_m)
  min_clearance_m: 0.25     # sphere to the CNN-built hull estimate: it misses real mirrors by up to ~0.15 m
  min_height_m: 0.05        # height above home (the downward rangefinder's, which SIH has): 10 % wheels
                            # are taken with the camera ~0.5 m above the ground
  max_height_m: 8.0
  min_range_clearance_m: 0.1  # sphere to what a forward rangefinder measures (SIH has none: unused)
  max_speed_m_s: 1.0
  max_yaw_rate_deg_s: 30.0
  geofence_radius_m: 15.0   # around the car's estimated centre

# The real-time runner (app/drivers/runner_config.py RunnerConfig): setpoints at 25 Hz, zero velocity when the mission's
# command is older than 0.3 s; follow's MJPEG frames arrive at the camera rate.
runner:
  setpoint_hz: 25.0
  watchdog_s: 0.3
  video_fps: 30.0
