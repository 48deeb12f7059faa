"""Looking at one world of a :class:`BatchSim`: offscreen frames (headless with ``MUJOCO_GL=egl``)
or the interactive viewer."""

from __future__ import annotations

import mujoco
import numpy as np

from .. import RenderingUnavailable


class WorldView:
    """A private ``MjData`` that mirrors one world's state, for rendering or viewing."""

    def __init__(self, sim):
        self.sim = sim
        self.data = mujoco.MjData(sim.model)

    def sync(self, world: int = 0) -> mujoco.MjData:
        """Copy ``world``'s state into :attr:`data` and compute its kinematics."""
        mujoco.mj_setState(self.sim.models[world], self.data, self.sim.physics_state[world],
                           mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(self.sim.models[world], self.data)
        return self.data


class WorldRenderer(WorldView):
    """RGB frames of one world, from a camera that follows the robot's base."""

    def __init__(self, sim, width: int = 640, height: int = 480, distance: float = 3.0):
        super().__init__(sim)
        offscreen = sim.model.vis.global_  # the offscreen framebuffer must hold the frame
        offscreen.offwidth, offscreen.offheight = max(offscreen.offwidth, width), max(offscreen.offheight, height)
        try:
            self._renderer = mujoco.Renderer(sim.model, height=height, width=width)
        except mujoco.FatalError as exc:  # no OpenGL platform for this process
            raise RenderingUnavailable(
                f"offscreen rendering needs an OpenGL context, and MuJoCo could not make one "
                f"({exc}); on a machine without a display set MUJOCO_GL=egl (or osmesa) before "
                f"mujoco is imported") from None
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = sim.model.body(sim.robot.base_name).id
        self.camera.distance, self.camera.elevation, self.camera.azimuth = distance, -15.0, 135.0

    def render(self, world: int = 0) -> np.ndarray:
        """[height, width, 3] uint8 image of ``world`` now."""
        self._renderer.update_scene(self.sync(world), camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()


def require_display() -> None:
    """A RuntimeError unless a display is set: without one, GLFW would print an error and end
    the process."""
    import os

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("render_mode='human' needs a display (DISPLAY is not set); "
                           "use render_mode='rgb_array' for headless rendering")


class WorldViewer(WorldView):
    """MuJoCo's passive viewer window on one world; needs a display."""

    def __init__(self, sim):
        require_display()
        super().__init__(sim)
        import mujoco.viewer

        try:
            self._viewer = mujoco.viewer.launch_passive(sim.model, self.data)
        except Exception as exc:  # no display, no GL: say so plainly
            raise RuntimeError(f"render_mode='human' needs a display: {exc}") from exc

    def show(self, world: int = 0) -> None:
        self.sync(world)
        self._viewer.sync()

    def close(self) -> None:
        self._viewer.close()
