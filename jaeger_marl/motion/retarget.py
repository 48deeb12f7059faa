"""The retargeting pipeline: human motion in, robot clips for the motion library out.

    resample to 50 Hz -> drop infeasible human frames -> stage 1 (size/proportion fit, once per
    motion) -> stage 2 (a method: IK teacher, MLP or direct copy) -> ground contact fix ->
    drop discontinuous / failed robot frames -> clips (dof_pos, root_pos, root_quat, 50 Hz)

A *method* is any object with ``poses(targets, keypoints) -> RobotPoses``:
:class:`IKMethod`, :class:`~jaeger_marl.motion.mlp.MLPRetargeter` and
:class:`~jaeger_marl.motion.direct_copy.DirectCopy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from ..robots.robot import Robot, check_built_for
from ..task.motion_library import Clip, MotionLibrary, piece_name
from .filters import HumanCriteria, RobotCriteria, clean_human_motion, keep_segments, robot_frame_mask
from .grounding import FootGeometry, ground_contact_fix, human_foot_clearance
from .human import HumanMotion
from .keypoints import Keypoint, robot_keypoints, usable_keypoints
from .poses import MjPoser, RobotPoses
from .resample import TARGET_FPS, resample
from .scaling import fit_skeleton


class Method(Protocol):
    def poses(self, targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> RobotPoses: ...

    def check_robot(self, robot: Robot) -> None:
        """Raise ValueError unless the method was built for ``robot``."""


class IKMethod:
    """The IK teacher as a pipeline method (torch needed)."""

    def __init__(self, robot: Robot, keypoints: tuple[Keypoint, ...] | None = None, config=None):
        from .ik import TEACHER_SMOOTHNESS, IKConfig, KeypointModel

        self.config = IKConfig(smoothness=TEACHER_SMOOTHNESS) if config is None else config
        self.model = KeypointModel(robot, keypoints or robot_keypoints(robot))

    def check_robot(self, robot: Robot) -> None:
        check_built_for(robot, self.model.robot, "the IK teacher")

    def poses(self, targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> RobotPoses:
        from .ik import solve_ik

        return solve_ik(self.model, targets, keypoints, self.config)


@dataclass(frozen=True)
class RetargetedClip:
    """A robot clip plus what it was fitted to: the targets and the per-frame keypoint error."""

    clip: Clip
    targets: np.ndarray  # (T, K, 3) robot-sized human keypoints
    keypoints: tuple[Keypoint, ...]
    keypoint_error: np.ndarray  # (T,) m


class Retargeter:
    """Human motion -> robot clips for one robot with one method.

    ``human_criteria`` / ``robot_criteria`` set the curation (None turns that side off).
    """

    def __init__(self, robot: Robot, method: Method | None, keypoints: tuple[Keypoint, ...] | None = None, *,
                 proportions: bool = True, human_criteria: HumanCriteria | None = HumanCriteria(),
                 robot_criteria: RobotCriteria | None = RobotCriteria(), fps: float = TARGET_FPS):
        if method is not None:  # None: stage 1 only (the skeleton fits and targets)
            method.check_robot(robot)
        self.robot = robot
        self.method = method
        self.keypoints = tuple(keypoints or robot_keypoints(robot))
        self.proportions = proportions
        self.human_criteria = human_criteria
        self.robot_criteria = robot_criteria
        self.fps = fps
        self.feet = FootGeometry(robot)
        self.poser = MjPoser(robot)

    def _stage1(self, motion: HumanMotion):
        """Yield (clean piece, its robot-sized targets, the keypoints, the skeleton fit)."""
        source, motion = motion, resample(motion, self.fps)
        keypoints = usable_keypoints(self.keypoints, motion.joint_names, motion.source)
        fit = fit_skeleton(self.robot, motion, keypoints, self.proportions)
        pieces = [motion] if self.human_criteria is None else clean_human_motion(
            motion, self.human_criteria, source)
        for piece in pieces:
            yield piece, fit.targets(piece), keypoints, fit

    def targets(self, motions: Sequence[HumanMotion]):
        """Yield (targets (T, K, 3), keypoints) of every clean piece: the pipeline up to stage 1,
        no method needed (e.g. MLP inputs without teacher labels)."""
        for motion in motions:
            for _, targets, keypoints, _ in self._stage1(motion):
                yield targets, keypoints

    def retarget(self, motion: HumanMotion) -> list[RetargetedClip]:
        if self.method is None:
            raise ValueError("this Retargeter has no method (built with None: stage 1 only, "
                             "targets()); give it IKMethod, MLPRetargeter or DirectCopy to retarget")
        out = []
        for piece, targets, keypoints, fit in self._stage1(motion):
            poses = self.method.poses(targets, keypoints)
            quat = poses.root_quat
            root = ground_contact_fix(self.feet, poses.root_pos, quat, poses.dof_pos,
                                      human_foot_clearance(piece, fit.scale))
            poses = RobotPoses(poses.dof_pos, root, poses.root_rot)
            error = self.poser.keypoint_error(keypoints, poses, targets)
            spans = [(0, piece.num_frames)]
            if self.robot_criteria is not None:
                fails = robot_frame_mask(poses.dof_pos, self.fps, self.robot.velocity_limit, error,
                                         self.robot_criteria)
                spans = keep_segments(fails, self.fps, self.robot_criteria.min_segment)
            for k, (a, b) in enumerate(spans):
                name = piece.name if spans == [(0, piece.num_frames)] else piece_name(piece.name, k)
                clip = Clip(name, self.fps, poses.dof_pos[a:b], root[a:b], quat[a:b])
                out.append(RetargetedClip(clip, targets[a:b], keypoints, error[a:b]))
        return out


def build_library(robot: Robot, clips: Sequence[RetargetedClip]) -> MotionLibrary:
    """A :class:`MotionLibrary` of the retargeted clips (names made unique)."""
    if not clips:
        raise ValueError("no clip survived retargeting and filtering; nothing to write")
    used: set[str] = set()
    renamed = []
    for rc in clips:
        c, count = rc.clip, 0
        name = c.name
        while name in used:  # a~1, a~2, ... past any name already taken, a given "a~1" too
            count += 1
            name = f"{c.name}~{count}"
        used.add(name)
        renamed.append(Clip(name, c.fps, c.dof_pos, c.root_pos, c.root_quat))
    return MotionLibrary(robot.name, robot.joint_names, renamed)
