# Built-in simulator defaults (see config/schema.py for each key's meaning and unit).
world:
  physics_dt_s: 0.002
  control_dt_s: 0.004
  ground_texture: true
  clutter: false
  light_azimuth_deg: 30.0
  light_elevation_deg: 60.0
  light_diffuse: 0.65
  light_ambient: 0.45
  light_headlight: 0.15
  light_shadows: false
drone:
  mass_kg: 1.5
  inertia_kg_m2:
  - 0.029
  - 0.029
  - 0.055
  arm_length_m: 0.25
  radius_m: 0.3
  thrust_to_weight: 2.2
  motor_time_constant_s: 0.03
  linear_drag_n_s_m: 0.35
  max_speed_xy_m_s: 5.0
  max_speed_up_m_s: 3.0
  max_speed_down_m_s: 1.5
  max_tilt_deg: 35.0
  max_yaw_rate_deg_s: 120.0
  max_accel_xy_m_s2: 4.0
  vel_xy_p: 1.8
  vel_xy_i: 0.4
  vel_z_p: 4.0
  vel_z_i: 2.0
  pos_xy_p: 0.95
  pos_z_p: 1.0
  att_p: 6.5
  yaw_p: 2.8
  rate_p: 0.15
  rate_d: 0.003
  rate_i: 0.2
  yaw_rate_p: 0.4
  yaw_rate_i: 0.1
  yaw_weight: 0.4
  max_rate_rp_deg_s: 220.0
  max_accel_z_m_s2: 4.0
  yaw_moment_per_thrust_m: 0.05
camera:
  width_px: 640
  height_px: 480
  fx_px: 320.0
  fy_px: 320.0
  cx_px: 320.0
  cy_px: 240.0
  distortion:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  rate_hz: 30.0
  latency_s: 0.04
  tilt_deg: 20.0          # down from level: a mirror or headlight is centred from above it, where
                          # its top face shows (at 10 deg, body-coloured mirrors seen level are lost)
  mount: stabilised
  position_body_m:
  - 0.12
  - 0.0
  - 0.03
  calibration_file: null
odometry:
  position_noise_m: 0.02
  position_drift_m_per_sqrt_s: 0.01
  velocity_noise_m_s: 0.02
  yaw_noise_deg: 0.3
  yaw_drift_deg_per_sqrt_s: 0.1
rangefinder:             # downward lidar at the body's centre (config/schema.py RangefinderConfig)
  enabled: true
  min_m: 0.05
  max_m: 8.0
  noise_m: 0.01
  rate_hz: 20.0
rangefinder_forward:     # forward multizone ToF cone at the body's centre (config/schema.py ForwardRangefinderConfig)
  enabled: true
  min_m: 0.04
  max_m: 4.0
  noise_m: 0.01
  rate_hz: 20.0
  fov_deg: 45.0
  rays: 7
battery:
  cells: 4
  full_cell_v: 4.2
  empty_cell_v: 3.5
  hover_endurance_s: 900.0
  capacity_mah: 5000.0
  internal_resistance_ohm: 0.02
  avionics_current_a: 0.5
  initial_pct: 100.0
autopilot:
  takeoff_alt_m: 2.5
  offboard_loss_timeout_s: 1.0
  offboard_loss_action: hold
  land_speed_m_s: 0.7
  takeoff_speed_m_s: 1.5
  return_alt_m: 5.0
  low_battery_pct: 15.0
  critical_battery_pct: 7.0
  disarm_after_land_s: 2.0
  disarm_preflight_s: 10.0
  offboard_fresh_s: 0.5
  datalink_loss_timeout_s: 10.0   # COM_DL_LOSS_T: no heartbeat from the app this long, in flight ->
  datalink_loss_action: land      # NAV_DLL_ACT (PX4 ships it disabled; a companion-flown drone sets it)
mavlink:
  host: 127.0.0.1
  offboard_port: 14540
  gcs_port: 14550
  offboard_local_port: 14580
  gcs_local_port: 18570
  system_id: 1
video:
  host: 127.0.0.1
  port: 8554
  jpeg_quality: 85
# Still air by default; `mavinspect eval --condition wind` sets a steady wind with gusts.
wind:
  speed_m_s: 0.0
  toward_deg: 0.0
  gust_std_m_s: 0.0
  gust_time_s: 3.0
