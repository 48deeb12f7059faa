"""Forward kinematics over many poses, for reference-derived targets and grounded start poses."""

from __future__ import annotations

import mujoco
import numpy as np

from ..robots.robot import Robot


class SoleKinematics:
    """World z of the left/right sole sites for full poses (compiled once, reused)."""

    def __init__(self, robot: Robot):
        self.model = robot.spec().compile()
        self.data = mujoco.MjData(self.model)
        self.sites = [self.model.site(f"{side}_sole").id for side in ("left", "right")]

    def heights(self, root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray) -> np.ndarray:
        """(T, 2) sole heights for T poses (root position, root quaternion wxyz, joint angles)."""
        out = np.empty((len(dof_pos), 2))
        qpos = self.data.qpos
        for i in range(len(dof_pos)):
            qpos[0:3], qpos[3:7], qpos[7:] = root_pos[i], root_quat[i], dof_pos[i]
            mujoco.mj_kinematics(self.model, self.data)
            out[i] = self.data.site_xpos[self.sites, 2]
        return out


def sole_heights(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                 dof_pos: np.ndarray) -> np.ndarray:
    """One-off form of :meth:`SoleKinematics.heights`."""
    return SoleKinematics(robot).heights(root_pos, root_quat, dof_pos)
