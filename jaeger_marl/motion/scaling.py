"""Stage 1 of the two-stage retargeting: fit the human's size and proportions to the robot's.

H2O fits SMPL shape parameters and one scale so the SMPL body in a rest pose matching the robot's
zero pose lands on the robot's keypoints (``grad_fit_h1_shape.py``, Adam, 1000 iterations). Our
inputs are joint positions, not SMPL parameters, so the same idea has a closed form:

1. human segment lengths along the keypoint tree: the median over frames of each parent-child
   distance (bones are rigid, so the median is the subject's bone length);
2. the matching rest pose: the human's segments laid along the robot's zero-pose segment
   directions; the global ``scale`` minimises sum_k |scale * h_k - r_k|^2 over root-relative
   keypoints, i.e. ``scale = <h, r> / <h, h>``;
3. segment proportions (``proportions=True``): each segment gets its own ratio robot length /
   human length, so targets have the robot's limb lengths but the human's bone directions.

Targets are then linear in the human joint positions, ``targets = matrix @ joints`` (the pelvis
path scaled by ``scale``), which the streaming MLP precomputes. They are shifted vertically once
per clip so planted feet sit at the robot's ankle height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..robots.robot import Robot
from .grounding import FootGeometry
from .human import HumanMotion
from .keypoints import Keypoint
from .poses import MjPoser

UPRIGHT = np.array([[1.0, 0.0, 0.0, 0.0]])


def robot_rest_keypoints(robot: Robot, keypoints: tuple[Keypoint, ...], dof_pos=None) -> np.ndarray:
    """(K, 3) keypoints with the root at the origin, upright, joints at ``dof_pos`` (default 0)."""
    dof = np.zeros((1, robot.num_dof)) if dof_pos is None else np.asarray(dof_pos)[None]
    return MjPoser(robot).keypoints(keypoints, np.zeros((1, 3)), UPRIGHT, dof)[0]


@dataclass(frozen=True)
class SkeletonFit:
    """Human-to-robot size fit for one subject; maps that subject's joints to robot-sized targets."""

    keypoints: tuple[Keypoint, ...]
    joint_names: tuple[str, ...]  # human joint order of ``matrix``'s columns
    scale: float
    ratios: np.ndarray  # (K,) length ratio of each keypoint's segment (pelvis: scale)
    matrix: np.ndarray  # (K, J) targets = matrix @ joints
    ankle_height: float  # robot ankle keypoints above the sole at the default pose, m
    robot: str  # the robot the subject was sized to

    def targets(self, motion: HumanMotion) -> np.ndarray:
        """(T, K, 3) robot-sized keypoint targets, planted feet at the robot's ankle height."""
        cols = [motion.index(n) for n in self.joint_names]
        out = np.einsum("kj,tjd->tkd", self.matrix, motion.positions[:, cols])
        ankles = [k for k, kp in enumerate(self.keypoints) if kp.name.endswith("_ankle")]
        out[..., 2] += self.ankle_height - np.percentile(out[:, ankles, 2].min(axis=1), 5)
        return out


def fit_skeleton(robot: Robot, motion: HumanMotion, keypoints: tuple[Keypoint, ...],
                 proportions: bool = True) -> SkeletonFit:
    """Stage 1 for one subject (one motion, or several of the same person concatenated)."""
    names = [kp.name for kp in keypoints]
    unknown = sorted({kp.parent for kp in keypoints if kp.parent and kp.parent not in names})
    if unknown:
        raise ValueError(f"keypoints: parent(s) {unknown} are not keypoints; keypoints are {names}")
    parent = [names.index(kp.parent) if kp.parent else -1 for kp in keypoints]
    if parent[0] != -1 or any(not 0 <= p < k for k, p in enumerate(parent) if k):
        raise ValueError("keypoints must start with the root (no parent) and every other keypoint "
                         "must name a parent listed before it")
    joints = tuple(dict.fromkeys(kp.human for kp in keypoints))
    col = [joints.index(kp.human) for kp in keypoints]
    human = motion.positions[:, [motion.index(j) for j in joints]]
    robot_rest = robot_rest_keypoints(robot, keypoints)
    human_len = np.ones(len(keypoints))
    robot_len = np.ones(len(keypoints))
    rest_dir = np.zeros((len(keypoints), 3))
    for k in range(1, len(keypoints)):
        p = parent[k]
        human_len[k] = np.median(np.linalg.norm(human[:, col[k]] - human[:, col[p]], axis=-1))
        seg = robot_rest[k] - robot_rest[p]
        robot_len[k] = np.linalg.norm(seg)
        rest_dir[k] = seg / max(robot_len[k], 1e-9)
    if (human_len[1:] < 1e-4).any():
        bad = [names[k] for k in range(1, len(keypoints)) if human_len[k] < 1e-4]
        raise ValueError(f"{motion.source}: keypoints {bad} coincide with their parents in the human data")
    # Matching rest pose: human lengths along the robot's segment directions, root-relative.
    human_rest = np.zeros((len(keypoints), 3))
    for k in range(1, len(keypoints)):
        human_rest[k] = human_rest[parent[k]] + human_len[k] * rest_dir[k]
    robot_rel = robot_rest - robot_rest[0]
    scale = float(np.sum(human_rest * robot_rel) / np.sum(human_rest * human_rest))
    ratios = robot_len / human_len if proportions else np.full(len(keypoints), scale)
    ratios[0] = scale
    matrix = np.zeros((len(keypoints), len(joints)))
    matrix[0, col[0]] = scale
    for k in range(1, len(keypoints)):
        matrix[k] = matrix[parent[k]]
        matrix[k, col[k]] += ratios[k]
        matrix[k, col[parent[k]]] -= ratios[k]
    ankles = [k for k, kp in enumerate(keypoints) if kp.name.endswith("_ankle")]
    stand = robot_rest_keypoints(robot, keypoints, robot.default_pose)
    sole = FootGeometry(robot).lowest(np.zeros((1, 3)), UPRIGHT, robot.default_pose[None])[0]
    return SkeletonFit(tuple(keypoints), joints, scale, ratios, matrix,
                       float(stand[ankles, 2].mean() - sole), robot.name)
