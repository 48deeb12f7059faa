"""Forward kinematics over many frames, for reference-derived targets (sole heights)."""

from __future__ import annotations

import mujoco
import numpy as np

from ..robots.robot import Robot


def sole_heights(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                 dof_pos: np.ndarray) -> np.ndarray:
    """(T, 2) world z of the left/right sole sites for each frame's full pose."""
    model = robot.spec().compile()
    data = mujoco.MjData(model)
    soles = [model.site(f"{side}_sole").id for side in ("left", "right")]
    out = np.empty((len(dof_pos), 2))
    for i in range(len(dof_pos)):
        data.qpos[0:3], data.qpos[3:7], data.qpos[7:] = root_pos[i], root_quat[i], dof_pos[i]
        mujoco.mj_kinematics(model, data)
        out[i] = data.site_xpos[soles, 2]
    return out
