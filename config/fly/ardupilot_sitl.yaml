# `mavinspect fly --config config/fly/ardupilot_sitl.yaml`: the inspection against a real ArduCopter SITL (the
# arducopter binary with its built-in "+" quadrotor, no camera of its own), `mavinspect sim follow` rendering the
# car from the pose ArduPilot reports:
#
#   ../shared/autopilots/ardupilot-sitl/run --workdir /tmp/ap --wait 120   # ArduCopter, ready in ~40 s
#   python -m app.cli sim follow --mavlink udpin:0.0.0.0:14550 --car sedan --car-at 7,0,0 --video-port 8554
#   python -m app.cli fly --connect udpin://0.0.0.0:14540 --video http://127.0.0.1:8554/video --mjpeg \
#       --config config/fly/ardupilot_sitl.yaml                           # Ctrl-C: hover, BRAKE, LAND
#   kill "$(cat /tmp/ap/sitl.pid)"
#
# Nothing here names the autopilot: MavsdkLink recognises ArduPilot from its heartbeat and flies MAVSDK's
# offboard in GUIDED, holds in BRAKE, lands in LAND, returns in RTL, arms in GUIDED, sends the take-off
# altitude in the take-off command and asks ArduPilot for the streams it reads (app/links/link_mavsdk.py).
# A partial file would do (keys left out keep mavinspect fly's defaults, app/cli/fly_config.py FlyConfig);
# every key that matters is spelled out. tests/unit/test_config.py loads every file in config/fly/,
# tests/e2e/test_ardupilot_sitl.py flies this one.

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

# null: config/missions/car_inspection.yaml. Its take-off altitude (2.5 m) is what ArduPilot flies: the link
# sends it in the take-off command (PX4 reads MIS_TAKEOFF_ALT instead). Battery: the SITL's simulated battery
# (BATT_MONITOR 4) drains in flight, from 100 % to 85 % in about a minute airborne here, and ArduPilot's own
# low-battery failsafe does nothing by default (BATT_FS_LOW_ACT 0: a warning), so the mission's low-battery
# abort (abort.low_battery_pct 20 %: hold, then land) is the one that acts; it leaves several minutes of this
# battery for the inspection (131-173 s in the simulator) and comes before any BATT_FS_* action a real
# ArduPilot may be set to. A real drone sets BATT_FS_LOW_ACT / BATT_FS_CRT_ACT (land or RTL) as its own
# last line.
mission_file: null

# The simulator's measured margins, as config/fly/px4_sitl.yaml (app/sim/safety_margins.py, the lockstep's CNN
# flights; also mavinspect fly's defaults): SafetyConfig's own defaults (min_clearance_m 1.0 from a drone of
# radius 0) keep the drone's centre 1 m off the hull estimate, where no headlight or mirror reaches its target
# area, and still let a 0.3 m drone touch a car whose hull the CNN estimated short.
safety:
  drone_radius_m: 0.3       # the collision sphere `sim follow` checks (config/sim.yaml drone.radius_m)
  min_clearance_m: 0.25     # sphere to the CNN-built hull estimate: it misses real mirrors by up to ~0.15 m
  min_height_m: 0.05        # height above home: a downward rangefinder's when ArduPilot reports one
                            # (DISTANCE_SENSOR; the shared SITL has none unless RNGFND1_TYPE 100 is set, as the
                            # tests do), else odometry's. 10 % wheels are taken with the camera ~0.5 m up
  max_height_m: 8.0
  min_range_clearance_m: 0.1  # sphere to what a forward rangefinder measures (the SITL has none: unused)
  max_speed_m_s: 1.0        # under GUIDED's own limits (WPNAV_SPEED 10 m/s, PILOT_SPEED_UP 2.5 m/s)
  max_yaw_rate_deg_s: 30.0  # every setpoint carries a yaw rate: with none ArduCopter turns to face its travel
  geofence_radius_m: 15.0   # around the car's estimated centre (ArduPilot's own fence, FENCE_RADIUS 150 m
                            # in the SITL's copter.parm, is off unless FENCE_ENABLE 1)

# The real-time runner (app/drivers/runner_config.py RunnerConfig): setpoints at 25 Hz, zero velocity when the mission's
# command is older than 0.3 s. ArduPilot has no offboard-loss failsafe like PX4's COM_OF_LOSS_T: GUIDED stops
# the drone (zero velocity, still GUIDED) once setpoints stop for GUID_TIMEOUT (3 s), which MAVSDK's own
# re-sending never lets happen while the app runs; this watchdog is what stops a stale command.
runner:
  setpoint_hz: 25.0
  watchdog_s: 0.3
  video_fps: 30.0
  land_timeout_s: 60.0      # LAND descends at LAND_SPEED 0.5 m/s below LAND_ALT_LOW (10 m): ~6 s from 2.5 m,
                            # longer from the top of the altitude band
