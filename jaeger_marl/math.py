"""Vectorised rotation helpers on (w, x, y, z) quaternions, batched over the leading axis."""

from __future__ import annotations

import numpy as np


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """Unit gravity (0, 0, -1) seen from the frames ``q`` [N,4]: -R(q)^T e_z, without cross products."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (w * y - x * z), -2 * (y * z + w * x), 2 * (x * x + y * y) - 1], axis=1)


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    """[N,4] (w,x,y,z) -> [N,3] roll, pitch, yaw (intrinsic z-y-x, as in ROS / legged_gym)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """[N] yaw angles -> [N,4] quaternions about z."""
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi
