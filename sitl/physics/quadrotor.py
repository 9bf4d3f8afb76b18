"""The quadrotor as a MuJoCo rigid body: its MJCF, named state accessors, wrench and contacts.

MuJoCo's world here is ENU (z up) and its bodies are FLU; everything this
module returns or accepts is world NED / body FRD (``control.geometry``).
A freejoint's ``qvel`` holds the linear velocity in the world frame and the
angular velocity in the body frame (MuJoCo's convention), which
:meth:`QuadrotorBody.state` converts. No raw ``qpos`` index is used outside
:class:`QuadrotorBody`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from config import DroneConfig
from control.geometry import (R_ENU_NED, R_FLU_FRD, R_NED_ENU, Pose, R_to_quat, pose_enu_to_ned,
                              pose_ned_to_enu, quat_to_R)

from sitl.types import VehicleState

BODY_NAME = "drone"
JOINT_NAME = "drone_root"
HULL_GEOM = "drone_hull"
# Geoms that count as the ground, not as an obstacle, besides planes and height fields.
GROUND_NAMES = ("ground", "floor")


def quadrotor_mjcf(cfg: DroneConfig, position_ned=None) -> str:
    """An MJCF ``<body name="drone">`` for a worldbody: freejoint, inertia, collision sphere.

    The collision geom ``drone_hull`` is a sphere of ``cfg.radius_m`` (props
    included) with rolling friction so that a landed drone does not roll; two
    thin crossed boxes ``drone_arm_*`` are visual only (no contacts, no mass).
    The body starts at ``position_ned`` (default: resting on the ground at the origin).
    """
    p_ned = (0.0, 0.0, -cfg.radius_m) if position_ned is None else position_ned
    T_enu_flu = pose_ned_to_enu(Pose.from_yaw(0.0, p_ned))  # heading north
    x, y, z = T_enu_flu.t
    qw, qx, qy, qz = R_to_quat(T_enu_flu.R)
    ixx, iyy, izz = cfg.inertia_kg_m2
    a, r = cfg.arm_length_m, cfg.radius_m
    arms = "".join(
        f'<geom name="drone_arm_{i}" type="box" size="{a:.4f} 0.012 0.008" euler="0 0 {ang}" '
        f'contype="0" conaffinity="0" group="4" density="0" rgba="0.15 0.15 0.15 1"/>'
        for i, ang in enumerate((45, -45)))
    return (
        f'<body name="{BODY_NAME}" pos="{x:.6f} {y:.6f} {z:.6f}" quat="{qw:.9f} {qx:.9f} {qy:.9f} {qz:.9f}">'
        f'<freejoint name="{JOINT_NAME}"/>'
        f'<inertial pos="0 0 0" mass="{cfg.mass_kg}" diaginertia="{ixx} {iyy} {izz}"/>'
        f'<geom name="{HULL_GEOM}" type="sphere" size="{r:.4f}" condim="6" '
        f'friction="1.0 0.02 0.02" density="0" rgba="0.9 0.5 0.1 0.15" group="3"/>'
        f'{arms}'
        f'<geom name="drone_core" type="box" size="0.06 0.04 0.025" contype="0" conaffinity="0" '
        f'group="4" density="0" rgba="0.9 0.4 0.1 1"/>'
        f'</body>')


def minimal_world_mjcf(cfg: DroneConfig, physics_dt_s: float = 0.002,
                       boxes: tuple = ()) -> str:
    """A tiny test world: ground plane ``ground``, the drone, and box obstacles.

    ``boxes`` holds ``(name, centre_ned, half_size_m)`` triples.
    """
    geoms = "".join(
        f'<geom name="{name}" type="box" pos="{" ".join(f"{v:.4f}" for v in R_ENU_NED @ np.asarray(c, float))}" '
        f'size="{" ".join(f"{v:.4f}" for v in np.abs(R_ENU_NED @ np.asarray(h, float)))}" rgba="0.3 0.3 0.8 1"/>'
        for name, c, h in boxes)
    return (
        f'<mujoco model="vehicle_test"><option timestep="{physics_dt_s}"/>'
        '<visual><quality shadowsize="0" offsamples="0"/></visual>'
        '<worldbody><light pos="0 0 10" dir="0 0 -1"/>'
        '<geom name="ground" type="plane" size="50 50 0.1" rgba="0.5 0.5 0.5 1"/>'
        f'{geoms}{quadrotor_mjcf(cfg)}</worldbody></mujoco>')


@dataclass(frozen=True)
class Contact:
    """One contact of the drone's hull: the other geom, its penetration and where (NED)."""

    other_geom: str
    penetration_m: float  # > 0 when the geoms overlap
    position_m: np.ndarray  # world NED


class QuadrotorBody:
    """Named access to the drone's rigid body in a MuJoCo model (see module docstring)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, cfg: DroneConfig):
        self.model, self.data, self.cfg = model, data, cfg
        self.body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, JOINT_NAME)
        if self.body_id < 0 or joint_id < 0:
            raise ValueError(f"model has no body {BODY_NAME!r} with freejoint {JOINT_NAME!r}; "
                             "add sitl.physics.quadrotor.quadrotor_mjcf(cfg) to its worldbody")
        self._qpos = int(model.jnt_qposadr[joint_id])
        self._qvel = int(model.jnt_dofadr[joint_id])
        self.geom_ids = frozenset(int(g) for g in np.flatnonzero(model.geom_bodyid == self.body_id))
        # Views into MjData's buffers (cheaper than fetching the arrays at every call).
        self._q = data.qpos[self._qpos:self._qpos + 7]
        self._v = data.qvel[self._qvel:self._qvel + 6]
        self._xmat = data.xmat[self.body_id]
        self._xfrc = data.xfrc_applied[self.body_id]

    # --- state -----------------------------------------------------------------------------

    def state(self) -> VehicleState:
        """True state: NED position/velocity, ``R_world_body`` (NED <- FRD), FRD body rates."""
        q, v = self._q, self._v
        T_ned_frd = pose_enu_to_ned(Pose(quat_to_R(q[3:7]), q[0:3]))
        return VehicleState(position_m=T_ned_frd.t, velocity_m_s=R_NED_ENU @ v[0:3],
                            R_world_body=T_ned_frd.R, angular_velocity_body_rad_s=R_FLU_FRD.T @ v[3:6])

    def set_pose(self, position_ned, yaw_rad: float) -> None:
        """Put the body's centre at ``position_ned``, level, heading ``yaw_rad``, at rest.

        The centre is ``cfg.radius_m`` above the ground when landed: see
        :meth:`place_on_ground`.
        """
        T_enu_flu = pose_ned_to_enu(Pose.from_yaw(yaw_rad, position_ned))
        self._q[0:3] = T_enu_flu.t
        self._q[3:7] = R_to_quat(T_enu_flu.R)
        self._v[:] = 0.0
        self._xfrc[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def place_on_ground(self, north_m: float, east_m: float, yaw_rad: float,
                        ground_down_m: float = 0.0) -> None:
        """Rest the hull on flat ground at NED height ``ground_down_m`` (0: MuJoCo's z = 0)."""
        self.set_pose(np.array([north_m, east_m, ground_down_m - self.cfg.radius_m]), yaw_rad)

    # --- forces ----------------------------------------------------------------------------

    def apply_wrench(self, thrust_n: float, torque_body_frd_nm, air_velocity_ned=None) -> None:
        """Collective thrust along body up (-z FRD), body torques (FRD), and linear drag.

        Written to ``data.xfrc_applied`` (world frame, at the centre of mass),
        which persists over the following ``mj_step`` calls; drag uses the
        velocity through the air at the time of this call (``air_velocity_ned``: the
        wind, sitl/physics/wind.py; None: still air).
        """
        R_enu_flu = self._xmat.reshape(3, 3)
        v_air = self._v[0:3] if air_velocity_ned is None else self._v[0:3] - R_ENU_NED @ np.asarray(air_velocity_ned)
        force_enu = R_enu_flu[:, 2] * float(thrust_n) - self.cfg.linear_drag_n_s_m * v_air
        torque_enu = R_enu_flu @ (R_FLU_FRD @ np.asarray(torque_body_frd_nm, dtype=float))
        self._xfrc[0:3] = force_enu
        self._xfrc[3:6] = torque_enu

    # --- contacts --------------------------------------------------------------------------

    def contacts(self) -> list[Contact]:
        """Every active contact between a drone geom and another geom."""
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in self.geom_ids) == (g2 in self.geom_ids):
                continue
            other = g2 if g1 in self.geom_ids else g1
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, other) or f"geom{other}"
            out.append(Contact(name, float(-c.dist), R_NED_ENU @ np.array(c.pos)))
        return out


def is_ground_geom(model: mujoco.MjModel, geom_id: int) -> bool:
    """Planes, height fields and world geoms named like the ground count as ground."""
    if model.geom_type[geom_id] in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD):
        return True
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom_id) or ""
    return model.geom_bodyid[geom_id] == 0 and name in GROUND_NAMES


def collisions(model: mujoco.MjModel, data: mujoco.MjData, body: QuadrotorBody) -> list[str]:
    """Names of the geoms (other than the ground) that the drone touches now, sorted, unique."""
    names = set()
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 in body.geom_ids) == (g2 in body.geom_ids):
            continue
        other = g2 if g1 in body.geom_ids else g1
        if not is_ground_geom(model, other):
            names.add(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, other) or f"geom{other}")
    return sorted(names)
