"""The built-in simulator: a MuJoCo car scene and quadrotor behind a PX4-like MAVLink face.

MuJoCo must render off-screen through EGL on a machine with no display; the
choice is made when ``mujoco`` is first imported, so it is set here, before any
module of this package imports it (a user's own MUJOCO_GL still wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
