"""The simulated world in lockstep: one MuJoCo model holding the car scene and the drone.

``SimWorld`` owns simulation time. ``step()`` advances one control period
(autopilot + cascade, then whole physics steps); ``poll_frames()`` returns the
camera frames whose latency has elapsed, stamped with their capture time. No
wall clock and no network here: the real-time server (``sitl.mavlink.serve``) and the
in-process lockstep link both drive this same object.
"""

from __future__ import annotations

import collections
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from config import SimConfig  # noqa: E402
from control.geometry import PinholeCamera, Pose, T_world_cam  # noqa: E402

from sitl.cars.car import CarSpec, build_car, load_car  # noqa: E402
from sitl.physics.quadrotor import quadrotor_mjcf  # noqa: E402
from sitl.render.scene import build_scene  # noqa: E402
from sitl.types import SimEvent  # noqa: E402
from sitl.physics.vehicle import SimVehicle  # noqa: E402

# Touching the ground faster than this is a crash, not a landing (PX4 lands at 0.7 m/s).
GROUND_IMPACT_SPEED_M_S = 1.5
# A start closer than this to the car's hull (beyond the drone's own radius) is refused.
START_CLEARANCE_M = 0.5


class CameraFrame:
    """One camera image with its capture time (simulation seconds) and the true camera pose.

    ``rgb`` may be rendered on first read (``render``: a callable of no argument). That is exact: the
    scene is static but for the drone, whose own geoms the camera never renders (sitl/render/render.py
    ``RENDERED_GROUPS``), so the image depends on the camera pose alone; a frame nobody looks at is
    then never rendered (the lockstep runner: the oracle reads the simulator's labels, not pixels,
    and the CNN's worker drops the frames it has no time for)."""

    __slots__ = ("index", "stamp_s", "T_world_cam", "shape", "_rgb", "_render")

    def __init__(self, index: int, stamp_s: float, rgb: np.ndarray | None, T_world_cam: Pose, render=None,
                 shape: tuple[int, int, int] | None = None):
        """``rgb`` the image, or None with ``render`` and ``shape`` (rows, columns, 3) to render it later."""
        if rgb is None and (render is None or shape is None):
            raise ValueError("CameraFrame: needs the image, or a way to render it and its shape")
        self.index, self.stamp_s, self.T_world_cam = index, stamp_s, T_world_cam
        self.shape = tuple(rgb.shape) if rgb is not None else tuple(shape)
        self._rgb, self._render = rgb, render

    @property
    def rgb(self) -> np.ndarray:
        if self._rgb is None:
            self._rgb, self._render = self._render(), None
        return self._rgb

    @property
    def rendered(self) -> bool:
        return self._rgb is not None

    def __repr__(self) -> str:
        return f"CameraFrame(index={self.index}, stamp_s={self.stamp_s:.3f}, rendered={self.rendered})"


class SimWorld:
    """Car + drone + camera, stepped in simulation time.

    ``start`` is the drone's ground position and heading (north_m, east_m, yaw_rad)
    in local NED with the car's centre at the origin, facing north, unless
    ``car_pose`` (north_m, east_m, yaw_rad) moves it.
    """

    def __init__(self, sim_cfg: SimConfig, car: str | CarSpec, start: tuple[float, float, float],
                 seed: int = 0, car_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 render: bool = True, lazy_frames: bool = False):
        self.cfg = sim_cfg
        self.rng = np.random.default_rng(seed)
        spec = load_car(car) if isinstance(car, str) else car
        self.car = build_car(spec)
        self.camera = PinholeCamera.from_config(sim_cfg.camera)
        self.scene = build_scene(self.car, car_pose, sim_cfg.world, self.camera, self.rng,
                                 extra_worldbody_xml=quadrotor_mjcf(sim_cfg.drone))
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self._check_start(start)
        self.vehicle = SimVehicle(sim_cfg, self.model, self.data, self.rng)
        self.vehicle.body.place_on_ground(start[0], start[1], start[2])
        self.port = _PortView(self.vehicle)  # what the MAVLink face talks to
        mujoco.mj_forward(self.model, self.data)
        self.physics_steps = round(sim_cfg.world.control_dt_s / sim_cfg.world.physics_dt_s)
        if abs(self.model.opt.timestep - sim_cfg.world.physics_dt_s) > 1e-12:
            raise ValueError(f"scene timestep {self.model.opt.timestep} s differs from world.physics_dt_s")
        self.time_s = 0.0
        self._steps = 0
        self._events: list[SimEvent] = []
        self._touching: set[str] = set()
        self._on_ground = True
        self._speed_m_s = 0.0
        self.collision_count = 0
        self._renderer = None
        self.render_time_s = 0.0
        self._render = render
        self.lazy_frames = bool(lazy_frames)  # frames render their pixels when first read (CameraFrame)
        self._next_frame_s = 0.0
        self._frame_index = 0
        self._pending: collections.deque[CameraFrame] = collections.deque()

    # --- time ----------------------------------------------------------------------------

    def step(self) -> None:
        """One control period: autopilot and cascade at ``now``, then the physics steps."""
        self.vehicle.control_step(self.time_s)
        for _ in range(self.physics_steps):
            mujoco.mj_step(self.model, self.data)
        self._steps += 1
        self.time_s = self._steps * self.cfg.world.control_dt_s
        self._check_collisions()
        for event in self.vehicle.pop_events():  # tee: the run log and the MAVLink face both see them
            self._events.append(event)
            self.port.events.append(event)
        if self._render and self.time_s + 1e-9 >= self._next_frame_s:
            self._capture()

    def advance_to(self, time_s: float, max_steps: int | None = None) -> int:
        """Step until simulation time reaches ``time_s``; returns the number of steps taken."""
        n = 0
        while self.time_s + 1e-12 < time_s and (max_steps is None or n < max_steps):
            self.step()
            n += 1
        return n

    # --- camera --------------------------------------------------------------------------

    def T_world_cam(self) -> Pose:
        """True pose of the camera's optical frame in the NED world."""
        truth = self.vehicle.truth()
        c = self.cfg.camera
        return T_world_cam(Pose(truth.R_world_body, truth.position_m), np.radians(c.tilt_deg),
                           c.position_body_m, stabilised=(c.mount == "stabilised"))

    @property
    def renderer(self):
        if self._renderer is None:
            from sitl.render.render import SceneRenderer

            self._renderer = SceneRenderer(self.scene, self.camera)
        return self._renderer

    def render(self, what=("rgb", "labels", "depth")):
        """Render the camera now (ground truth labels and depth included)."""
        return self.renderer.render(self.data, self.T_world_cam(), what=what)

    def _render_rgb(self, T: Pose) -> np.ndarray:
        t0 = time.perf_counter()
        rgb = self.renderer.render(self.data, T, what=("rgb",)).rgb
        self.render_time_s += time.perf_counter() - t0  # for `sim bench`; not simulation time
        return rgb

    def _capture(self) -> None:
        T = self.T_world_cam()
        if self.lazy_frames:
            frame = CameraFrame(self._frame_index, self.time_s, None, T, render=lambda: self._render_rgb(T),
                                shape=(self.camera.height_px, self.camera.width_px, 3))
        else:
            frame = CameraFrame(self._frame_index, self.time_s, self._render_rgb(T), T)
        self._pending.append(frame)
        self._frame_index += 1
        self._next_frame_s += 1.0 / self.cfg.camera.rate_hz
        if self._next_frame_s < self.time_s:  # never queue a burst after a stall
            self._next_frame_s = self.time_s + 1.0 / self.cfg.camera.rate_hz

    def poll_frames(self) -> list[CameraFrame]:
        """Frames captured at least ``camera.latency_s`` ago, oldest first."""
        out = []
        while self._pending and self._pending[0].stamp_s + self.cfg.camera.latency_s <= self.time_s + 1e-9:
            out.append(self._pending.popleft())
        return out

    # --- events and safety ---------------------------------------------------------------

    def _check_start(self, start) -> None:
        north, east, _ = start
        p_car = self.scene.T_world_car.inverse() @ np.array([north, east, -self.cfg.drone.radius_m])
        d = self.car.distance_to_hull_m(p_car)
        if d < self.cfg.drone.radius_m + START_CLEARANCE_M:
            raise ValueError(f"start {north:g},{east:g} is {'inside' if d < 0 else 'too close to'} the car "
                             f"(clearance {d:.2f} m; need {self.cfg.drone.radius_m + START_CLEARANCE_M:.2f} m)")

    def _check_collisions(self) -> None:
        """A collision event on each new contact with the car (or clutter), and on hard ground impacts."""
        truth = self.vehicle.truth()
        touching = set(self.vehicle.collisions())
        on_ground = any(c.other_geom == "ground" for c in self.vehicle.body.contacts())
        if on_ground and not self._on_ground and self._speed_m_s > GROUND_IMPACT_SPEED_M_S:
            touching.add("ground")
        for name in sorted(touching - self._touching):
            self.collision_count += 1
            self._events.append(SimEvent(self.time_s, "collision",
                                         {"geom": name, "position_m": truth.position_m.round(3).tolist(),
                                          "speed_m_s": round(self._speed_m_s, 2)}))
        self._touching = touching - {"ground"} if not on_ground else touching
        self._on_ground = on_ground
        self._speed_m_s = float(np.linalg.norm(truth.velocity_m_s))

    def clearance_m(self) -> float:
        """True distance from the drone's collision sphere to the car's hull."""
        p_car = self.scene.T_world_car.inverse() @ self.vehicle.truth().position_m
        return float(self.car.distance_to_hull_m(p_car) - self.cfg.drone.radius_m)

    def pop_events(self) -> list[SimEvent]:
        """Everything that happened since the last call: collisions and the vehicle's events."""
        events, self._events = self._events, []
        return events


class _PortView:
    """The vehicle as an AutopilotPort, with its own copy of the vehicle's events.

    The world drains the vehicle's events every step (for the run log); the
    MAVLink face reads its copy here, so neither consumer steals from the other.
    """

    def __init__(self, vehicle: SimVehicle):
        self._vehicle = vehicle
        self.events: list[SimEvent] = []

    def __getattr__(self, name):
        return getattr(self._vehicle, name)

    def pop_events(self) -> list[SimEvent]:
        events, self.events = self.events, []
        return events
