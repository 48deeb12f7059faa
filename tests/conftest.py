"""Shared test setup: headless rendering.

MuJoCo picks its OpenGL backend when ``mujoco`` is first imported, so the choice has to be made
before any test module imports it; EGL works without a display. An explicit MUJOCO_GL wins.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
