"""MLP input features: robot-sized keypoints relative to the pelvis, in the heading frame.

Removing the root position and heading makes the pose description invariant to where the subject
stands and which way it faces, the usual normalisation of learned retargeters and trackers
(e.g. PHC/H2O observations). The heading is the direction the hips face: the left-minus-right hip
vector turned by -90 deg about z.
"""

from __future__ import annotations

import math

import numpy as np

from .keypoints import Keypoint
from .rotations import axis_rotation, yaw_of


def _hip_index(keypoints: tuple[Keypoint, ...]) -> tuple[int, int]:
    names = [k.name for k in keypoints]
    return names.index("left_hip"), names.index("right_hip")


def heading_yaw(targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> np.ndarray:
    """(T,) heading angle of each frame's hips."""
    left, right = _hip_index(keypoints)
    return yaw_of(targets[:, left] - targets[:, right]) - 0.5 * math.pi


def heading_rotation(targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> np.ndarray:
    """(T, 3, 3) yaw-only rotations facing the hips' heading."""
    return axis_rotation("z", heading_yaw(targets, keypoints))


def pose_features(targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> np.ndarray:
    """(T, 3 (K - 1)) keypoints minus the pelvis (keypoint 0), rotated into the heading frame."""
    if keypoints[0].name != "pelvis":
        raise ValueError("the first keypoint must be the pelvis")
    rel = targets[:, 1:] - targets[:, :1]
    yaw = heading_yaw(targets, keypoints)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    out = np.empty_like(rel)
    out[..., 0] = c * rel[..., 0] + s * rel[..., 1]
    out[..., 1] = -s * rel[..., 0] + c * rel[..., 1]
    out[..., 2] = rel[..., 2]
    return out.reshape(len(targets), -1)
