"""Stage 2 of the two-stage retargeting (the IK teacher): keypoint IK over a whole clip at once.

Re-implements H2O's motion fit (``human2humanoid scripts/data_process/grad_fit_h1.py``: all frames
of a sequence in one batch, gradient descent on the robot's differentiable FK, joint angles
clamped to their ranges after every step) with PHC's refinements (``fit_smpl_motion.py``: the root
orientation, initialised heading-only, and the root position are optimised too; a small posture
prior). Adam with cosine decay replaces Adadelta (H2O's Adadelta lr=100 reached 0.10-0.18 m in
our anchor run, Adam 0.05-0.08 m). The optional ``smoothness`` term penalises the second
difference of joint angles along time. Off (the default) every frame is solved independently, as
in H2O and the paper's IK baseline, and ambiguous joints (a straight arm's yaw, gimbal-locked
shoulders) wander from frame to frame; ``TEACHER_SMOOTHNESS`` keeps one solution branch along the
clip and is what the library and the MLP's training pairs use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..robots.robot import Robot
from ._torch import require_torch
from .fk import RobotKinematics, matrix_to_rotation_6d, rotation_6d_to_matrix
from .features import heading_rotation
from .keypoints import Keypoint
from .poses import RobotPoses

torch = require_torch()


TEACHER_SMOOTHNESS = 1.0  # measured on procedural clips (H1): d2 RMS 0.20 -> 0.010 rad, error +12%


@dataclass(frozen=True)
class IKConfig:
    iterations: int = 400
    learning_rate: float = 0.05
    final_lr_fraction: float = 0.05  # cosine decay to this fraction of the learning rate
    posture: float = 1e-3  # weight of |q - default pose|^2, picks a natural solution when ambiguous
    smoothness: float = 0.0  # weight of |q[t+1] - 2 q[t] + q[t-1]|^2 (0 = frames independent)

    def __post_init__(self):
        if self.iterations < 1 or not 0 < self.learning_rate < math.inf:
            raise ValueError(f"IKConfig needs iterations >= 1 and a finite learning_rate > 0, got {self}")
        if not 0 <= self.final_lr_fraction <= 1:  # 0: the cosine decays to zero at the end
            raise ValueError(f"IKConfig needs final_lr_fraction in [0, 1], got {self}")
        if not (0 <= self.posture < math.inf and 0 <= self.smoothness < math.inf):  # NaN fails too
            raise ValueError(f"IKConfig weights must be finite and >= 0, got {self}")


class KeypointModel:
    """The robot FK restricted to a keypoint table: root pose + joints -> keypoint positions."""

    def __init__(self, robot: Robot, keypoints: tuple[Keypoint, ...], dtype=torch.float32):
        self.robot = robot
        self.keypoints = tuple(keypoints)
        self.kinematics = RobotKinematics(robot, dtype)
        self.body_idx = torch.as_tensor([self.kinematics.body_index(k.body) for k in keypoints])
        self.offsets = torch.as_tensor(np.array([k.offset for k in keypoints]), dtype=dtype)
        self.lower = torch.tensor(robot.joint_range[:, 0], dtype=dtype)
        self.upper = torch.tensor(robot.joint_range[:, 1], dtype=dtype)
        self.dtype = dtype

    def __call__(self, root_pos, root_rot, dof_pos, select=None):
        idx = self.body_idx if select is None else self.body_idx[select]
        off = self.offsets if select is None else self.offsets[select]
        return self.kinematics.points(root_pos, root_rot, dof_pos, idx, off)

    def subset(self, keypoints: tuple[Keypoint, ...]):
        """Index tensor of ``keypoints`` (a subset of this model's table, by name)."""
        names = [k.name for k in self.keypoints]
        return torch.as_tensor([names.index(k.name) for k in keypoints])


def solve_ik(model: KeypointModel, targets: np.ndarray, keypoints: tuple[Keypoint, ...],
             config: IKConfig = IKConfig()) -> RobotPoses:
    """Joint angles and root pose for every frame so the keypoints meet ``targets`` (T, K, 3).

    Every frame starts from the default pose, the root at the pelvis target facing the hips'
    heading. (Starting from the direct angle copy instead was measured worse: its Euler-branch
    switches carry over into the solution.)
    """
    n = len(targets)
    dt = model.dtype
    select = model.subset(keypoints)
    goal = torch.as_tensor(targets, dtype=dt)
    q0 = torch.tensor(model.robot.default_pose, dtype=dt)
    q = q0.repeat(n, 1).requires_grad_()
    pelvis = [k.name for k in keypoints].index("pelvis")
    root_pos = goal[:, pelvis].clone().requires_grad_()
    heading = torch.tensor(heading_rotation(targets, keypoints), dtype=dt)
    root_6d = matrix_to_rotation_6d(heading).requires_grad_()
    opt = torch.optim.Adam([q, root_pos, root_6d], lr=config.learning_rate)
    decay = lambda i: config.final_lr_fraction + (1 - config.final_lr_fraction) * 0.5 * (
        1 + math.cos(math.pi * i / config.iterations))
    schedule = torch.optim.lr_scheduler.LambdaLR(opt, decay)
    for _ in range(config.iterations):
        opt.zero_grad(set_to_none=True)
        pts = model(root_pos, rotation_6d_to_matrix(root_6d), q, select)
        loss = ((pts - goal) ** 2).sum(-1).mean()
        if config.posture:
            loss = loss + config.posture * ((q - q0) ** 2).mean()
        if config.smoothness and n > 2:
            loss = loss + config.smoothness * ((q[2:] - 2 * q[1:-1] + q[:-2]) ** 2).mean()
        loss.backward()
        opt.step()
        schedule.step()
        with torch.no_grad():
            q.copy_(torch.maximum(torch.minimum(q, model.upper), model.lower))
    with torch.no_grad():
        rot = rotation_6d_to_matrix(root_6d)
    # clamped in float32 above; the robot's float64 limits are what a joint must respect
    lo, hi = model.robot.joint_range[:, 0], model.robot.joint_range[:, 1]
    return RobotPoses(np.clip(q.detach().double().numpy(), lo, hi), root_pos.detach().double().numpy(),
                      rot.double().numpy())
