"""The embedded default motion: procedural clips, so the env runs with no dataset.

Each clip blends between random keyframe poses with a smoothstep (C1, zero velocity at keys), so
it stays inside the convex hull of its keyframes and hence inside the joint limits. Keyframes move
the upper body within part of each joint's range around the default pose; "squat" clips also bend
the legs with hip = -s, knee = +2s, ankle = -s, which keeps the feet flat under the hips. The root
height is set by forward kinematics so the lower sole touches the ground in every frame.
"""

from __future__ import annotations

import numpy as np

from ..robots.robot import Robot
from .kinematics import sole_heights
from .motion_library import Clip, MotionLibrary

UPPER_FRACTION = 0.35  # keyframes reach this fraction of each upper joint's half-range
SQUAT_DEPTH = (0.0, 0.45)  # rad added to the knee half-angle


def _keyframe(robot: Robot, rng: np.random.Generator, squat: bool) -> np.ndarray:
    q = robot.default_pose.copy()
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    up = robot.upper_idx
    half = 0.5 * (hi[up] - lo[up])
    q[up] = np.clip(q[up] + rng.uniform(-1, 1, up.size) * UPPER_FRACTION * half,
                    lo[up] + 0.05 * half, hi[up] - 0.05 * half)
    if squat:
        s = rng.uniform(*SQUAT_DEPTH)
        for k, name in enumerate(robot.joint_names):
            if "hip_pitch" in name or ("ankle" in name and "roll" not in name):
                q[k] -= s
            elif "knee" in name:
                q[k] += 2 * s
        q = np.clip(q, lo, hi)
    return q


def _smooth_path(keys: np.ndarray, key_times: np.ndarray, t: np.ndarray) -> np.ndarray:
    seg = np.clip(np.searchsorted(key_times, t, side="right") - 1, 0, len(key_times) - 2)
    u = (t - key_times[seg]) / (key_times[seg + 1] - key_times[seg])
    u = u * u * (3 - 2 * u)
    return keys[seg] * (1 - u[:, None]) + keys[seg + 1] * u[:, None]


def grounded_root_height(robot: Robot, dof_pos: np.ndarray) -> np.ndarray:
    """Pelvis height per frame that puts the lower sole site on z = 0 (upright pelvis)."""
    t = len(dof_pos)
    upright = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    return -sole_heights(robot, np.zeros((t, 3)), upright, dof_pos).min(axis=1)


def procedural_library(robot: Robot, num_clips: int = 32, duration: float = 8.0, *,
                       fps: float = 50.0, seed: int = 0) -> MotionLibrary:
    """``num_clips`` clips of ``duration`` s: upper-body gestures, half of them with squats."""
    if num_clips < 1 or duration <= 0:
        raise ValueError(f"need num_clips >= 1 and duration > 0, got {num_clips}, {duration}")
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * fps)) + 1) / fps
    clips = []
    for c in range(num_clips):
        squat = c % 2 == 1
        gaps = rng.uniform(0.6, 1.5, size=max(2, int(round(duration))))  # ~1 key per second
        key_times = np.concatenate([[0.0], np.cumsum(gaps)]) * (duration / gaps.sum())
        # Clips start and end at the default pose, so consecutive clips join without a jump.
        keys = np.stack([robot.default_pose] + [_keyframe(robot, rng, squat)
                                                for _ in range(len(key_times) - 2)]
                        + [robot.default_pose])
        dof = _smooth_path(keys, key_times, t)
        root = np.zeros((len(t), 3))
        root[:, 2] = grounded_root_height(robot, dof)
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
        clips.append(Clip(f"procedural_{'squat' if squat else 'arms'}_{c:03d}", fps, dof, root, quat))
    return MotionLibrary(robot.name, robot.joint_names, clips)
