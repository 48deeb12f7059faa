"""Resampling human motion to the policy rate (50 Hz) by linear interpolation of positions.

Down-sampling first low-passes with a Gaussian (sigma = half the rate ratio, in source frames) so
high-rate mocap jitter does not alias into the 50 Hz clip; H2O instead drops frames (``skip``).
"""

from __future__ import annotations

import numpy as np

from .human import HumanMotion

TARGET_FPS = 50.0


def gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Smooth along axis 0 with a Gaussian of ``sigma`` samples (edges padded by repetition)."""
    if sigma <= 0:
        return x
    radius = max(1, int(np.ceil(3 * sigma)))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    return sum(w * padded[k:k + len(x)] for k, w in enumerate(taps))


def resample(motion: HumanMotion, fps: float = TARGET_FPS) -> HumanMotion:
    """The same motion sampled at ``fps`` over the same duration."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if abs(motion.fps - fps) < 1e-9:
        return motion
    ratio = motion.fps / fps
    src = gaussian_smooth(motion.positions, 0.5 * ratio if ratio > 1 else 0.0)
    duration = (motion.num_frames - 1) / motion.fps
    f = np.arange(int(np.floor(duration * fps + 1e-9)) + 1) * ratio
    i0 = np.minimum(np.floor(f).astype(np.int64), motion.num_frames - 1)
    i1 = np.minimum(i0 + 1, motion.num_frames - 1)
    w = (f - i0)[:, None, None]
    return HumanMotion(motion.name, fps, src[i0] * (1 - w) + src[i1] * w, motion.joint_names,
                       motion.source)
