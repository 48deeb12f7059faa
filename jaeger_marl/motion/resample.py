"""Resampling human motion to the policy rate (50 Hz) by linear interpolation of positions.

Down-sampling first low-passes with a Gaussian (sigma = half the rate ratio, in source frames) so
high-rate mocap jitter does not alias into the 50 Hz clip; H2O instead drops frames (``skip``).
"""

from __future__ import annotations

import numpy as np

from .human import HumanMotion

TARGET_FPS = 50.0


def kernel_radius(sigma: float) -> int:
    """Taps either side of the centre of :func:`gaussian_smooth`'s kernel (0: no smoothing)."""
    return max(1, int(np.ceil(3 * sigma))) if sigma > 0 else 0


def gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Smooth along axis 0 with a Gaussian of ``sigma`` samples (edges padded by repetition)."""
    if sigma <= 0:
        return x
    radius = kernel_radius(sigma)
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    return sum(w * padded[k:k + len(x)] for k, w in enumerate(taps))


def smoothing_sigma(src_fps: float, fps: float) -> float:
    """The low-pass before down-sampling, in source frames (0: none, when up-sampling)."""
    ratio = src_fps / fps
    return 0.5 * ratio if ratio > 1 else 0.0


def source_reach(src_fps: float, fps: float) -> int:
    """How many source frames either side of its time a resampled frame depends on (the
    smoothing kernel's radius, plus one for the interpolation)."""
    return kernel_radius(smoothing_sigma(src_fps, fps)) + 1


def resampled_length(num_frames: int, src_fps: float, fps: float) -> int:
    """Frames of a ``num_frames`` clip at ``src_fps`` once resampled to ``fps`` (same duration)."""
    if abs(src_fps - fps) < 1e-9:
        return num_frames
    return int(np.floor((num_frames - 1) / src_fps * fps + 1e-9)) + 1


def resample(motion: HumanMotion, fps: float = TARGET_FPS) -> HumanMotion:
    """The same motion sampled at ``fps`` over the same duration."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if abs(motion.fps - fps) < 1e-9:
        return motion
    frames = resampled_length(motion.num_frames, motion.fps, fps)
    if frames < 2:  # before the smoothing, whose kernel grows with the rate
        raise ValueError(f"{motion.source or motion.name}: {motion.num_frames} frames at {motion.fps:g} fps "
                         f"last {(motion.num_frames - 1) / motion.fps:.3g} s, less than two frames at {fps:g} fps")
    ratio = motion.fps / fps
    src = gaussian_smooth(motion.positions, smoothing_sigma(motion.fps, fps))
    f = np.arange(frames) * ratio
    i0 = np.minimum(np.floor(f).astype(np.int64), motion.num_frames - 1)
    i1 = np.minimum(i0 + 1, motion.num_frames - 1)
    w = (f - i0)[:, None, None]
    return HumanMotion(motion.name, fps, src[i0] * (1 - w) + src[i1] * w, motion.joint_names,
                       motion.source)
