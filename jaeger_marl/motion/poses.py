"""Robot poses produced by any retargeting method, and MuJoCo's own kinematics to evaluate them.

Evaluation (keypoint errors, foot heights, rest poses) deliberately runs through
``mujoco.mj_kinematics`` rather than our torch FK, so the numbers do not depend on the code that
produced the poses and need no torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import mujoco
import numpy as np

from ..robots.robot import Robot
from .keypoints import Keypoint
from .rotations import matrix_to_quat


@dataclass(frozen=True)
class RobotPoses:
    """Retargeted frames: joint angles in robot order, root position and rotation matrix."""

    dof_pos: np.ndarray  # (T, ndof)
    root_pos: np.ndarray  # (T, 3)
    root_rot: np.ndarray  # (T, 3, 3)

    @property
    def root_quat(self) -> np.ndarray:
        """(T, 4) (w, x, y, z)."""
        return matrix_to_quat(self.root_rot)


class MjPoser:
    """Sets whole-robot poses on one MjData and runs ``mj_kinematics`` frame by frame."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.model = robot.spec().compile()
        self.data = mujoco.MjData(self.model)
        self._dof_adr = [self.model.jnt_qposadr[self.model.joint(n).id] for n in robot.joint_names]
        self._root_adr = self.model.jnt_qposadr[self.model.body(robot.base_name).jntadr[0]]

    def each_frame(self, root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray) -> Iterator[int]:
        """Yield frame indices; when each is yielded, ``self.data`` holds that frame's kinematics."""
        a = self._root_adr
        for t in range(len(dof_pos)):
            self.data.qpos[a:a + 3], self.data.qpos[a + 3:a + 7] = root_pos[t], root_quat[t]
            self.data.qpos[self._dof_adr] = dof_pos[t]
            mujoco.mj_kinematics(self.model, self.data)
            yield t

    def keypoints(self, keypoints: tuple[Keypoint, ...], root_pos, root_quat, dof_pos) -> np.ndarray:
        """(T, K, 3) world positions of the keypoints."""
        bodies = [self.model.body(k.body).id for k in keypoints]
        offsets = np.array([k.offset for k in keypoints])
        out = np.empty((len(dof_pos), len(keypoints), 3))
        for t in self.each_frame(root_pos, root_quat, dof_pos):
            rot = self.data.xmat[bodies].reshape(-1, 3, 3)
            out[t] = self.data.xpos[bodies] + np.einsum("kij,kj->ki", rot, offsets)
        return out

    def keypoint_error(self, keypoints: tuple[Keypoint, ...], poses: RobotPoses, targets: np.ndarray) -> np.ndarray:
        """(T,) mean distance (m) between the robot's keypoints and ``targets`` per frame."""
        pts = self.keypoints(keypoints, poses.root_pos, poses.root_quat, poses.dof_pos)
        return np.linalg.norm(pts - targets, axis=-1).mean(axis=1)
