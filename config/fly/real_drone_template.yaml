# `mavinspect fly --config my_drone.yaml`: a TEMPLATE for a real drone (PX4 or ArduPilot, through MAVSDK).
# Copy it, set every key listed in `must_set` at the bottom for YOUR drone, then delete it from `must_set`:
# `mavinspect fly` refuses to start while `must_set` lists a key, or while camera.calibration_file names a
# file that does not exist, with one line naming this file and the key, e.g.
#   mavinspect: error: my_drone.yaml: camera.calibration_file: still a placeholder (listed in must_set): ...
# It also refuses margins the mission cannot meet (app/cli/fly_config.py: drone_radius_m + min_clearance_m
# beyond the deepest part depth floor's reach, 0.57 m with the shipped mission and camera).
#
#   mavinspect fly --connect serial:///dev/ttyUSB0:921600 --video rtsp://192.168.1.10:8554/cam \
#       --config my_drone.yaml                      # or udpin://0.0.0.0:14540 over Wi-Fi; Ctrl-C: hover, hold, land
#
# Keys left out keep mavinspect fly's defaults (app/cli/fly_config.py FlyConfig: the simulator's measured CNN
# margins, app/sim/safety_margins.py); every key that matters is spelled out here. Values below that are not in
# must_set are the simulator's, which the lockstep evaluation measured (docs/results.md). Angles in degrees,
# units in the names. tests/unit/test_config.py loads every file in config/fly/; tests/unit/test_fly_config.py
# checks that this one is refused as shipped.

camera:
  # MUST SET: your camera's OpenCV calibration YAML (cv2.FileStorage or ROS camera_info: camera_matrix,
  # distortion_coefficients, image_width, image_height), e.g. from `cv2.calibrateCamera` on a checkerboard.
  # It overrides the intrinsics below. A relative path counts from the directory you run mavinspect in.
  calibration_file: CHANGE-ME/camera_calibration.yaml
  width_px: 640             # ignored when the calibration file is read (it has its own image size)
  height_px: 480
  fx_px: 320.0
  fy_px: 320.0
  cx_px: 320.0
  cy_px: 240.0
  rate_hz: 30.0             # frames per second the video source delivers
  latency_s: 0.1            # MUST SET: capture to arrival over your video link (Wi-Fi RTSP: ~0.1-0.3 s): a frame
                            # is paired with the odometry at arrival - latency_s (an http MJPEG stream read with
                            # --mjpeg carries its own capture stamps instead)
  tilt_deg: 20.0            # MUST SET: the optical axis's tilt down from level (the shipped CNNs saw 20 deg)
  mount: stabilised         # MUST SET: stabilised (a roll/pitch gimbal: the camera follows yaw only) or fixed
  position_body_m: [0.12, 0.0, 0.03]  # MUST SET: camera centre from the drone's centre, body FRD (forward,
                                      # right, down), metres

# null: config/missions/car_inspection.yaml (take-off to 2.5 m, 8 parts, the depth floors the margin check uses).
mission_file: null

safety:
  drone_radius_m: 0.3       # MUST SET: your drone's collision sphere, props included (centre to prop tip + a little)
  min_clearance_m: 0.25     # sphere to the CNN-built hull estimate (the simulator's CNN margin; it misses real
                            # mirrors by up to ~0.15 m). Wider makes headlights and mirrors unreachable
  min_range_clearance_m: 0.1  # sphere to what a forward rangefinder measures (used only when the drone has one)
  min_height_m: 0.3         # height above home; with a downward rangefinder (DISTANCE_SENSOR) it is the
                            # rangefinder's, else odometry's, which drifts: keep it above that drift (0.05 in the
                            # simulator, whose drone has one; 10 % wheels want the camera ~0.5 m up)
  max_height_m: 6.0         # must stay above the mission's take-off altitude (2.5 m)
  max_speed_m_s: 1.0
  max_yaw_rate_deg_s: 30.0
  brake_gain: 3.0           # a measured approach faster than the margin allows (a gust) is braked by 3x the
                            # excess; it reads the autopilot's velocity estimate, so it is only as good as that
  # MUST SET: the box the drone must stay in, (north_min, north_max, east_min, east_max) metres in the autopilot's
  # local NED frame (origin where its EKF set it, normally the take-off point). Measure it on site: clear of
  # people, trees and other cars. It replaces geofence_radius_m. Set the autopilot's own fence as well
  # (PX4 GF_*, ArduPilot FENCE_*) as the last line.
  geofence_box_ned_m: [-10.0, 10.0, -10.0, 10.0]
  geofence_radius_m: 15.0   # around the car's estimated centre; used only without a box

# The mission's abort thresholds for this drone (null: the mission file's, 20 % and 1.0 s).
abort:
  low_battery_pct: 30.0     # MUST SET: below this the mission holds, then lands. Leave the landing's reserve of
                            # YOUR battery; the autopilot's own failsafes act below it (PX4 BAT_LOW_THR,
                            # BAT_CRIT_THR, COM_LOW_BAT_ACT; ArduPilot BATT_LOW_VOLT, BATT_FS_LOW_ACT, BATT_FS_CRT_ACT)
  link_lost_s: 1.0          # no telemetry this long: the mission aborts (hold, land)

# The real-time runner (app/drivers/runner_config.py RunnerConfig), the link timeouts included.
runner:
  setpoint_hz: 25.0         # body-velocity setpoints, >= 20 Hz: PX4 leaves offboard after COM_OF_LOSS_T without
                            # them (then COM_OBL_RC_ACT); ArduPilot's GUIDED stops after GUID_TIMEOUT (3 s)
  watchdog_s: 0.3           # the mission's command older than this -> zero velocity
  link_end_s: 3.0           # telemetry silent this long -> the runner lands and ends (Wi-Fi drop-outs: keep >= 2 s)
  stall_s: 2.0              # one mission step longer than this -> the runner lands and ends
  command_timeout_s: 5.0    # an autopilot command (arm, take-off, hold, land) not acknowledged in this long fails
  land_timeout_s: 60.0      # landing from the altitude band's top at the autopilot's landing speed
  video_fps: 30.0           # frame rate written into the run folder's video.avi
  takeoff_wait_s: 30.0      # the take-off waits this long for a video frame and a perception result; without
                            # both it is refused and nothing is armed (a drone never leaves the ground blind)

# The keys above whose values are placeholders. Delete each entry once you have set that key for your drone;
# `mavinspect fly` starts only when this list is empty (or absent).
must_set:
  - camera.calibration_file
  - camera.latency_s
  - camera.tilt_deg
  - camera.mount
  - camera.position_body_m
  - safety.drone_radius_m
  - safety.geofence_box_ned_m
  - abort.low_battery_pct
