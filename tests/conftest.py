"""Test-wide setup: render off-screen through EGL (the GL backend is fixed at mujoco's first import,
and some test modules import mujoco before any sitl module)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
