"""Typed configuration of the vehicle, its camera and the simulator.

Units are in the field names (``_m``, ``_s``, ``_deg``, ``_hz``, ``_px``).
Angles in YAML are degrees for people; code converts to radians once, at use.
Defaults describe a small PX4 quadrotor with a 640x480 wide-angle camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

from .loader import bounded


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera on the drone's nose (optical frame: x right, y down, z forward)."""

    width_px: int = bounded(640, lo=16, hi=4096)
    height_px: int = bounded(480, lo=16, hi=4096)
    fx_px: float = bounded(320.0, lo=1.0, lo_open=True)
    fy_px: float = bounded(320.0, lo=1.0, lo_open=True)
    cx_px: float = bounded(320.0, lo=0.0)
    cy_px: float = bounded(240.0, lo=0.0)
    # OpenCV (k1, k2, p1, p2, k3); the simulator renders undistorted images.
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    rate_hz: float = bounded(30.0, lo=1.0, hi=240.0)
    latency_s: float = bounded(0.04, lo=0.0, hi=2.0)
    # Downward tilt of the optical axis from the horizontal (positive looks down).
    tilt_deg: float = bounded(20.0, lo=-90.0, hi=90.0)
    # "stabilised": roll/pitch gimbal, the camera follows only yaw; "fixed": rigid to the body.
    mount: Literal["stabilised", "fixed"] = "stabilised"
    # Camera centre in body FRD, metres.
    position_body_m: tuple[float, float, float] = (0.12, 0.0, 0.03)
    # An OpenCV calibration YAML (camera_matrix, distortion_coefficients, image_width,
    # image_height); when given it overrides the intrinsics above.
    calibration_file: str | None = None

    def __post_init__(self):
        if self.cx_px > self.width_px or self.cy_px > self.height_px:
            raise ValueError("principal point (cx_px, cy_px) lies outside the image")
        if len(self.distortion) not in (4, 5, 8):
            raise ValueError("distortion must have 4, 5 or 8 coefficients")


@dataclass(frozen=True)
class DroneConfig:
    """Rigid-body quadrotor and its PX4-like cascade (velocity -> attitude -> rates)."""

    mass_kg: float = bounded(1.5, lo=0.05, hi=50.0)
    inertia_kg_m2: tuple[float, float, float] = (0.029, 0.029, 0.055)
    arm_length_m: float = bounded(0.25, lo=0.02, hi=2.0)
    # Radius of the collision sphere around the body (props included).
    radius_m: float = bounded(0.3, lo=0.02, hi=2.0)
    thrust_to_weight: float = bounded(2.2, lo=1.05, hi=10.0)
    motor_time_constant_s: float = bounded(0.03, lo=0.001, hi=0.5)
    linear_drag_n_s_m: float = bounded(0.35, lo=0.0)
    # Limits, as PX4's MPC_* parameters.
    max_speed_xy_m_s: float = bounded(5.0, lo=0.1, hi=30.0)
    max_speed_up_m_s: float = bounded(3.0, lo=0.1, hi=20.0)
    max_speed_down_m_s: float = bounded(1.5, lo=0.1, hi=20.0)
    max_tilt_deg: float = bounded(35.0, lo=5.0, hi=80.0)
    max_yaw_rate_deg_s: float = bounded(120.0, lo=1.0, hi=720.0)
    max_accel_xy_m_s2: float = bounded(4.0, lo=0.1, hi=30.0)
    # Cascade gains (PX4 names in comments).
    vel_xy_p: float = bounded(1.8, lo=0.0)  # MPC_XY_VEL_P_ACC
    vel_xy_i: float = bounded(0.4, lo=0.0)  # MPC_XY_VEL_I_ACC
    vel_z_p: float = bounded(4.0, lo=0.0)  # MPC_Z_VEL_P_ACC
    vel_z_i: float = bounded(2.0, lo=0.0)  # MPC_Z_VEL_I_ACC
    pos_xy_p: float = bounded(0.95, lo=0.0)  # MPC_XY_P
    pos_z_p: float = bounded(1.0, lo=0.0)  # MPC_Z_P
    att_p: float = bounded(6.5, lo=0.0)  # MC_ROLL_P / MC_PITCH_P
    yaw_p: float = bounded(2.8, lo=0.0)  # MC_YAW_P
    rate_p: float = bounded(0.15, lo=0.0)  # MC_ROLLRATE_P (scaled by inertia in the sim)
    rate_d: float = bounded(0.003, lo=0.0)  # MC_ROLLRATE_D
    rate_i: float = bounded(0.2, lo=0.0)  # MC_ROLLRATE_I / MC_PITCHRATE_I
    yaw_rate_p: float = bounded(0.4, lo=0.0)  # MC_YAWRATE_P
    yaw_rate_i: float = bounded(0.1, lo=0.0)  # MC_YAWRATE_I
    # MC_YAW_WEIGHT: how much of the yaw error the attitude controller corrects against tilt.
    yaw_weight: float = bounded(0.4, lo=0.01, hi=1.0)
    max_rate_rp_deg_s: float = bounded(220.0, lo=10.0, hi=2000.0)  # MC_ROLLRATE_MAX
    max_accel_z_m_s2: float = bounded(4.0, lo=0.1, hi=30.0)  # MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX
    # Rotor drag torque per newton of rotor thrust (yaw authority), metres.
    yaw_moment_per_thrust_m: float = bounded(0.05, lo=0.001, hi=1.0)


@dataclass(frozen=True)
class OdometryConfig:
    """Local position and yaw as a cheap drone reports them: truth + drift + noise."""

    position_noise_m: float = bounded(0.02, lo=0.0)
    # Random-walk intensity: after t seconds the drift's std is this * sqrt(t).
    position_drift_m_per_sqrt_s: float = bounded(0.01, lo=0.0)
    velocity_noise_m_s: float = bounded(0.02, lo=0.0)
    yaw_noise_deg: float = bounded(0.3, lo=0.0)
    yaw_drift_deg_per_sqrt_s: float = bounded(0.1, lo=0.0)


@dataclass(frozen=True)
class RangefinderConfig:
    """A downward rangefinder (a TFmini / LightWare-class lidar) fixed to the body, at its centre.

    It measures along the body's down axis to whatever is below (the ground, or the car), as its
    MAVLink DISTANCE_SENSOR reports it: slant range, Gaussian noise, and nothing (no message
    value in range) outside ``[min_m, max_m]``. The app uses it as the altitude floor's height
    (control/safety.py), which odometry's vertical drift cannot move.
    """

    KEY: ClassVar[str] = "rangefinder"  # its key in sim.yaml, for errors
    enabled: bool = True
    min_m: float = bounded(0.05, lo=0.0, hi=10.0)
    max_m: float = bounded(8.0, lo=0.1, hi=200.0)
    noise_m: float = bounded(0.01, lo=0.0, hi=1.0)
    rate_hz: float = bounded(20.0, lo=0.1, hi=1000.0)

    def __post_init__(self):
        if self.max_m <= self.min_m:
            raise ValueError(f"{self.KEY}: max_m ({self.max_m}) must exceed min_m ({self.min_m})")


@dataclass(frozen=True)
class ForwardRangefinderConfig(RangefinderConfig):
    """A forward multizone time-of-flight ranger (a VL53L5CX-class sensor: ~4 m, a 45 deg field) at the body's centre.

    It reports the nearest surface inside a cone of full angle ``fov_deg`` about the body's
    forward axis (``rays`` x ``rays`` rays over the cone's square, those inside it cast), as its
    MAVLink DISTANCE_SENSOR (orientation ROTATION_NONE) says; nothing outside ``[min_m, max_m]``.
    The app keeps the drone's sphere ``min_range_clearance_m`` (control/safety.py) from it: the
    hull estimate comes from the CNN's keypoints and drifting odometry, this distance from neither.
    45 deg, not a single zone's 27: a drone centring a headlight from above came within 0.05 m of a
    van's hood edge 16 deg below its forward axis (lockstep CNN evaluation, van_a).
    """

    KEY: ClassVar[str] = "rangefinder_forward"
    min_m: float = bounded(0.04, lo=0.0, hi=10.0)
    max_m: float = bounded(4.0, lo=0.1, hi=200.0)
    fov_deg: float = bounded(45.0, lo=0.0, hi=90.0)
    rays: int = bounded(7, lo=1, hi=31)


@dataclass(frozen=True)
class BatteryConfig:
    cells: int = bounded(4, lo=1, hi=14)
    full_cell_v: float = bounded(4.2, lo=1.0, hi=5.0)
    empty_cell_v: float = bounded(3.5, lo=1.0, hi=5.0)
    # Flight time from full to empty at hover.
    hover_endurance_s: float = bounded(900.0, lo=10.0)
    capacity_mah: float = bounded(5000.0, lo=1.0)
    # Pack internal resistance (voltage sag under load) and the current drawn with motors off.
    internal_resistance_ohm: float = bounded(0.02, lo=0.0, hi=5.0)
    avionics_current_a: float = bounded(0.5, lo=0.0, hi=100.0)
    # Charge at power-on, percent (tests and failsafe drills start below full).
    initial_pct: float = bounded(100.0, lo=0.0, hi=100.0)

    def __post_init__(self):
        if self.empty_cell_v >= self.full_cell_v:
            raise ValueError("empty_cell_v must be below full_cell_v")


@dataclass(frozen=True)
class AutopilotConfig:
    """PX4 behaviour that the app must cope with, under PX4's parameter names."""

    takeoff_alt_m: float = bounded(2.5, lo=0.5, hi=100.0)  # MIS_TAKEOFF_ALT
    offboard_loss_timeout_s: float = bounded(1.0, lo=0.1, hi=60.0)  # COM_OF_LOSS_T
    # What PX4 does when offboard setpoints stop (COM_OBL_RC_ACT): hold, land or return.
    offboard_loss_action: Literal["hold", "land", "return"] = "hold"
    land_speed_m_s: float = bounded(0.7, lo=0.1, hi=5.0)  # MPC_LAND_SPEED
    takeoff_speed_m_s: float = bounded(1.5, lo=0.1, hi=10.0)  # MPC_TKO_SPEED
    return_alt_m: float = bounded(5.0, lo=1.0, hi=200.0)  # RTL_RETURN_ALT
    low_battery_pct: float = bounded(15.0, lo=0.0, hi=100.0)  # BAT_LOW_THR * 100
    critical_battery_pct: float = bounded(7.0, lo=0.0, hi=100.0)  # BAT_CRIT_THR * 100
    disarm_after_land_s: float = bounded(2.0, lo=0.0, hi=60.0)  # COM_DISARM_LAND
    disarm_preflight_s: float = bounded(10.0, lo=0.0, hi=600.0)  # COM_DISARM_PRFLT
    # Offboard may be entered only if a setpoint arrived this recently (PX4: ~0.5 s).
    offboard_fresh_s: float = bounded(0.5, lo=0.05, hi=10.0)
    # Data link lost: no HEARTBEAT from the ground station / companion (the app's MAVSDK beats at 1 Hz) for
    # COM_DL_LOSS_T, in flight, after one was heard -> NAV_DLL_ACT. PX4 ships NAV_DLL_ACT disabled; a drone
    # flown by a companion computer sets it, and the simulator lands (a dead app: offboard loss -> Hold -> Land).
    datalink_loss_timeout_s: float = bounded(10.0, lo=1.0, hi=300.0)  # COM_DL_LOSS_T
    datalink_loss_action: Literal["none", "hold", "land", "return"] = "land"  # NAV_DLL_ACT


@dataclass(frozen=True)
class MavlinkConfig:
    """Where the simulator's MAVLink endpoint sends, as PX4 SITL does."""

    host: str = "127.0.0.1"
    offboard_port: int = bounded(14540, lo=1, hi=65535)  # the API client binds this
    gcs_port: int = bounded(14550, lo=1, hi=65535)  # a ground station binds this
    # Local ports the simulator binds (PX4 SITL: 14580 and 18570); 0 picks a free one.
    offboard_local_port: int = bounded(14580, lo=0, hi=65535)
    gcs_local_port: int = bounded(18570, lo=0, hi=65535)
    system_id: int = bounded(1, lo=1, hi=255)


@dataclass(frozen=True)
class VideoConfig:
    """The camera served as MJPEG over HTTP (multipart/x-mixed-replace)."""

    host: str = "127.0.0.1"
    port: int = bounded(8554, lo=0, hi=65535)
    jpeg_quality: int = bounded(85, lo=10, hi=100)


@dataclass(frozen=True)
class WorldConfig:
    physics_dt_s: float = bounded(0.002, lo=0.0001, hi=0.02)
    # Control (autopilot) period; must be a whole number of physics steps.
    control_dt_s: float = bounded(0.004, lo=0.0005, hi=0.05)
    ground_texture: bool = True
    clutter: bool = False
    light_azimuth_deg: float = bounded(30.0, lo=-360.0, hi=360.0)
    light_elevation_deg: float = bounded(60.0, lo=5.0, hi=90.0)
    # The sun's and the sky's (ambient) intensity, the camera-borne fill light, and whether the
    # sun casts shadows (a cost of the live render: off unless a condition asks for it).
    light_diffuse: float = bounded(0.65, lo=0.0, hi=1.0)
    light_ambient: float = bounded(0.45, lo=0.0, hi=1.0)
    light_headlight: float = bounded(0.15, lo=0.0, hi=1.0)
    light_shadows: bool = False

    def __post_init__(self):
        ratio = self.control_dt_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"control_dt_s ({self.control_dt_s}) must be a whole number "
                             f"of physics_dt_s ({self.physics_dt_s})")


@dataclass(frozen=True)
class WindConfig:
    """A steady wind and its gusts, as the drone's drag feels them (sitl/physics/wind.py); 0: still air.

    The air moves toward ``toward_deg`` (NED heading: 0 north, 90 east) at ``speed_m_s``; gusts add a
    horizontal first-order Gauss-Markov velocity with this standard deviation and correlation time
    (the Dryden model's low-frequency part), drawn from the world's seed on a stream of its own."""

    speed_m_s: float = bounded(0.0, lo=0.0, hi=20.0)
    toward_deg: float = bounded(0.0, lo=-360.0, hi=360.0)
    gust_std_m_s: float = bounded(0.0, lo=0.0, hi=10.0)
    gust_time_s: float = bounded(3.0, lo=0.05, hi=600.0)


@dataclass(frozen=True)
class SimConfig:
    """Everything the built-in simulator needs; ``config/sim.yaml`` holds the defaults."""

    world: WorldConfig = field(default_factory=WorldConfig)
    drone: DroneConfig = field(default_factory=DroneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    rangefinder: RangefinderConfig = field(default_factory=RangefinderConfig)
    rangefinder_forward: ForwardRangefinderConfig = field(default_factory=ForwardRangefinderConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    video: VideoConfig = field(default_factory=VideoConfig)
