"""Plain joint-position files: ``.npz`` with ``positions`` (T, J, 3), ``fps`` and ``joint_names`` (J,).

Positions are global, metres, z-up. ``joint_names`` are canonical SMPL names, or any names plus a
``mapping`` {file name: canonical name}; joints the retargeter does not use may be absent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ...atomic import atomic_write
from ...npz import open_npz
from ..human import HumanMotion, canonical_motion

FIELDS = ("positions", "fps", "joint_names")


def load_joint_npz(path: str | Path, mapping: Mapping[str, str] | None = None) -> HumanMotion:
    path = Path(path)
    with open_npz(path, "joint-position file", FIELDS) as data:
        positions, fps = data["positions"], data.frame_rate("fps")
        joint_names = list(data.names("joint_names", ndim=1))  # str or bytes
    if not (np.issubdtype(positions.dtype, np.floating) or np.issubdtype(positions.dtype, np.integer)):
        raise ValueError(f"{path}: field 'positions' must be real numbers, got dtype {positions.dtype}")
    return canonical_motion(path.stem, fps, positions, joint_names, str(path), mapping)


def save_joint_npz(motion: HumanMotion, path: str | Path) -> None:
    """Write a motion in this format (used by tests and to cache converted datasets), atomically
    and to exactly ``path`` (numpy would add ``.npz`` to a name without it)."""
    with atomic_write(path) as f:
        np.savez(f, positions=motion.positions, fps=np.float64(motion.fps),
                 joint_names=np.array(motion.joint_names))
