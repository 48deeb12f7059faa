"""Batched rotation helpers on numpy arrays: matrices, (w, x, y, z) quaternions, Euler angles."""

from __future__ import annotations

import numpy as np

AXES = "xyz"


def axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (...) about the principal axis ``"x"``, ``"y"`` or ``"z"``."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    i = AXES.index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    out = np.zeros(angle.shape + (3, 3))
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(order: str, angles: np.ndarray) -> np.ndarray:
    """Intrinsic rotation R = R_a(angles[..., 0]) R_b(angles[..., 1]) ... for ``order`` = "ab..."."""
    angles = np.asarray(angles, dtype=np.float64)
    out = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(order):
        out = out @ axis_rotation(axis, angles[..., k])
    return out


def matrix_to_euler(order: str, rot: np.ndarray) -> np.ndarray:
    """Angles (..., 3) with ``euler_to_matrix(order, angles) == rot`` for three distinct axes.

    Tait-Bryan decomposition; the middle angle lies in [-pi/2, pi/2].
    """
    if sorted(order) != list(AXES):
        raise ValueError(f"Euler order must be a permutation of 'xyz', got {order!r}")
    i, j, k = (AXES.index(a) for a in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # even (cyclic) or odd permutation
    r = np.asarray(rot, dtype=np.float64)
    b = np.arcsin(np.clip(sign * r[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * r[..., j, k], r[..., k, k])
    c = np.arctan2(-sign * r[..., i, j], r[..., i, i])
    return np.stack([a, b, c], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) (w, x, y, z) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit (w, x, y, z) with w >= 0, numerically safe for any rotation."""
    r = np.asarray(rot, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # The four candidate (unnormalised) quaternions; pick the best-conditioned one per element.
    cand = np.stack([
        np.stack([1 + m00 + m11 + m22, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                  r[..., 1, 0] - r[..., 0, 1]], -1),
        np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + m00 - m11 - m22, r[..., 0, 1] + r[..., 1, 0],
                  r[..., 0, 2] + r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0], 1 - m00 + m11 - m22,
                  r[..., 1, 2] + r[..., 2, 1]], -1),
        np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1],
                  1 - m00 - m11 + m22], -1),
    ], -2)
    best = np.argmax(np.stack([m00 + m11 + m22, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def orthonormal_frame(primary: np.ndarray, hint: np.ndarray, axes: str = "zx") -> np.ndarray:
    """(..., 3, 3) right-handed frames (columns = axes x, y, z) built from two directions.

    ``axes[0]`` points exactly along ``primary``; ``axes[1]`` is the part of ``hint`` orthogonal
    to it; the third axis completes the frame. Degenerate input still gives a rotation: a zero
    ``primary`` stands for the world's ``axes[0]``, and a ``hint`` along it (a straight limb) or
    zero for some direction orthogonal to it.
    """
    i, j = (AXES.index(a) for a in axes)
    a = _unit(primary, lambda: np.eye(3)[i])
    b = _orthogonal_part(hint, a)
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    if (norm < NEARLY_PARALLEL).any():
        # a hint (nearly) along the primary: its rounding leaves b visibly off orthogonal, so
        # project once more; where nothing is left, any direction orthogonal to the primary
        b = np.where(norm <= DEGENERATE, _perpendicular(a),
                     _orthogonal_part(b / np.maximum(norm, DEGENERATE), a))
        norm = np.linalg.norm(b, axis=-1, keepdims=True)
    b = b / norm
    cols = [None, None, None]
    cols[i], cols[j] = a, b
    k = 3 - i - j
    cols[k] = np.cross(cols[(k + 1) % 3], cols[(k + 2) % 3])
    return np.stack(cols, axis=-1)


DEGENERATE = 1e-9  # a direction shorter than this (m) is taken as undefined
NEARLY_PARALLEL = 1e-4  # m of hint left off the primary below which b is projected twice


def _unit(v: np.ndarray, fallback) -> np.ndarray:
    """``v`` normalised along its last axis; ``fallback()`` (unit vectors) where it is degenerate.
    The fallback is only built when some vector needs it, which keeps the usual call cheap."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    small = norm <= DEGENERATE
    if not small.any():
        return v / norm
    return np.where(small, fallback(), v / np.maximum(norm, DEGENERATE))


def _orthogonal_part(v: np.ndarray, unit: np.ndarray) -> np.ndarray:
    return v - np.sum(v * unit, axis=-1, keepdims=True) * unit


def _perpendicular(unit: np.ndarray) -> np.ndarray:
    """Unit vectors orthogonal to ``unit``: its cross product with the axis least aligned with it."""
    least_aligned = np.eye(3)[np.argmin(np.abs(unit), axis=-1)]
    side = np.cross(unit, least_aligned)
    return side / np.linalg.norm(side, axis=-1, keepdims=True)


def yaw_of(vec_xy: np.ndarray) -> np.ndarray:
    """Heading angle of planar direction vectors (..., >=2)."""
    return np.arctan2(vec_xy[..., 1], vec_xy[..., 0])
