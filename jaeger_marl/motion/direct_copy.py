"""HumanPlus-style direct angle copy: the human's local joint rotations become robot joint angles.

HumanPlus (Fu et al. 2024) copies SMPL-X joint rotations onto the humanoid's matching joints. Our
inputs are positions, so each human segment gets a frame from its keypoints (pelvis, chest, upper
arm, forearm, thigh, shank, foot), defined so that a human standing like the robot's zero pose
(arms down, forearms forward, legs straight, feet flat) has identity local rotations. Each local
rotation is split into Euler angles in the order of the robot chain's own joint axes and copied
joint by joint, clipped to the limits. Like the original it ignores what differs between the
bodies: tilted joint frames, axis offsets, segment lengths - the paper's weakest baseline.
"""

from __future__ import annotations

import numpy as np

from ..robots.robot import Robot, check_built_for
from .keypoints import Keypoint
from .poses import RobotPoses
from .rotations import AXES, axis_rotation, matrix_to_euler, orthonormal_frame

# Ankle-to-toe line of a flat canonical human foot, below the horizontal (0.055 m down over 0.12 m).
FOOT_REST_PITCH = float(np.arctan2(0.055, 0.12))
PARTS = ("hip", "knee", "ankle", "torso", "shoulder", "elbow")
# (parent segment, child segment) of each robot joint group.
_SEGMENTS = {"torso": ("pelvis", "chest"), "hip": ("pelvis", "thigh"), "knee": ("thigh", "shank"),
             "ankle": ("shank", "foot"), "shoulder": ("chest", "upper_arm"), "elbow": ("upper_arm", "forearm")}


def joint_chains(robot: Robot) -> dict[tuple[str, str], list[tuple[int, str, float]]]:
    """Robot joints grouped by (side, part), each as (column, axis letter, +1 or -1 for an axis
    along or against it) in chain order."""
    model = robot.spec().compile()
    chains: dict[tuple[str, str], list[tuple[int, str, float]]] = {}
    for col, name in enumerate(robot.joint_names):
        side = next((s for s in ("left", "right") if name.startswith(s)), "")
        part = next((p for p in PARTS if p in name), None)
        if part is None:
            raise ValueError(f"robot {robot.name!r}: cannot tell which body part joint {name!r} moves")
        axis = model.jnt_axis[model.joint(name).id]
        k = int(np.abs(axis).argmax())
        if abs(axis[k]) < 0.999:
            raise ValueError(f"robot {robot.name!r}: joint {name!r} axis {axis} is not a principal axis")
        chains.setdefault((side, part), []).append((col, AXES[k], float(np.sign(axis[k]))))
    return chains


def segment_frames(targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> dict[str, np.ndarray]:
    """(T, 3, 3) world frames of the human segments, per side ("left_thigh", ..., "pelvis", "chest")."""
    idx = {k.name: i for i, k in enumerate(keypoints)}
    p = lambda name: targets[:, idx[name]]
    mid_shoulder = 0.5 * (p("left_shoulder") + p("right_shoulder"))
    up = mid_shoulder - p("pelvis")
    frames = {"pelvis": orthonormal_frame(p("left_hip") - p("right_hip"), up, "yz"),
              "chest": orthonormal_frame(p("left_shoulder") - p("right_shoulder"), up, "yz")}
    forward = frames["pelvis"][..., 0]
    for side in ("left", "right"):
        s = lambda part: p(f"{side}_{part}")
        foot = s("toe") - s("ankle") if f"{side}_toe" in idx else forward
        frames[f"{side}_thigh"] = orthonormal_frame(s("hip") - s("knee"), foot, "zx")
        frames[f"{side}_shank"] = orthonormal_frame(s("knee") - s("ankle"), foot, "zx")
        shank_y = frames[f"{side}_shank"][..., 1]
        frames[f"{side}_foot"] = orthonormal_frame(foot, shank_y, "xy") @ axis_rotation("y", -FOOT_REST_PITCH)
        upper = orthonormal_frame(s("shoulder") - s("elbow"), s("hand") - s("elbow"), "zx")
        frames[f"{side}_upper_arm"] = upper
        frames[f"{side}_forearm"] = orthonormal_frame(s("hand") - s("elbow"), upper[..., 1], "xy")
    return frames


def _into_range(angles: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shift each angle by a multiple of 2 pi towards [lo, hi]; also return the leftover violation."""
    centre = 0.5 * (lo + hi)
    shifted = angles + 2 * np.pi * np.round((centre - angles) / (2 * np.pi))
    return shifted, np.maximum(lo - shifted, 0) + np.maximum(shifted - hi, 0)


def _chain_angles(order: str, local: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euler angles of ``local`` for a chain, choosing of the two Tait-Bryan solutions
    (a, b, c) and (a + pi, pi - b, c + pi) the one that best fits the joint limits."""
    a = matrix_to_euler(order, local)
    b = a + np.array([np.pi, 0.0, np.pi])
    b[:, 1] = np.pi - a[:, 1]
    n = len(lo)
    first, v1 = _into_range(a[:, :n], lo, hi)
    second, v2 = _into_range(b[:, :n], lo, hi)
    if n < 3:  # the dropped angles must be ~0 for the kept ones to mean anything
        v1 = v1 + np.abs(np.sin(0.5 * (a[:, n:]))).sum(-1, keepdims=True)
        v2 = v2 + np.abs(np.sin(0.5 * (b[:, n:]))).sum(-1, keepdims=True)
    pick_second = v2.sum(-1) < v1.sum(-1) - 1e-9
    return np.where(pick_second[:, None], second, first)


class DirectCopy:
    """Per-frame joint angles (and root pose) by copying human local rotations."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.chains = joint_chains(robot)

    def check_robot(self, robot: Robot) -> None:
        check_built_for(robot, self.robot, "the direct copy")

    def joint_angles(self, targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> np.ndarray:
        frames = segment_frames(targets, keypoints)
        q = np.tile(self.robot.default_pose, (len(targets), 1))
        lo, hi = self.robot.joint_range[:, 0], self.robot.joint_range[:, 1]
        for (side, part), chain in self.chains.items():
            parent, child = _SEGMENTS[part]
            name = lambda seg: seg if seg in ("pelvis", "chest") else f"{side}_{seg}"
            local = np.swapaxes(frames[name(parent)], -1, -2) @ frames[name(child)]
            letters = "".join(a for _, a, _ in chain)
            order = letters + "".join(a for a in AXES if a not in letters)
            cols, sign = [c for c, _, _ in chain], np.array([s for _, _, s in chain])
            # a joint about -y turns by minus the angle about +y, within its limits negated
            low, high = np.where(sign > 0, lo[cols], -hi[cols]), np.where(sign > 0, hi[cols], -lo[cols])
            q[:, cols] = sign * _chain_angles(order, local, low, high)
        return np.clip(q, lo, hi)

    def poses(self, targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> RobotPoses:
        """Copied joint angles; the root at the pelvis target with the human pelvis' orientation."""
        pelvis = [k.name for k in keypoints].index("pelvis")
        return RobotPoses(self.joint_angles(targets, keypoints), targets[:, pelvis].copy(),
                          segment_frames(targets, keypoints)["pelvis"])
