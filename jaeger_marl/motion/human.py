"""The one internal human-motion format every source produces and every retargeter reads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..task.motion_library import MAX_FPS
from .skeleton import SMPL_JOINTS


@dataclass(frozen=True)
class HumanMotion:
    """Global joint positions of one human clip.

    ``positions`` is (T, J, 3) in metres, world frame z-up; ``joint_names`` (J,) are canonical
    SMPL names (:mod:`jaeger_marl.motion.skeleton`), any subset in any order; ``source`` names the
    file (or generator) it came from, so later errors can point at it.
    """

    name: str
    fps: float
    positions: np.ndarray
    joint_names: tuple[str, ...]
    source: str = "<memory>"

    def __post_init__(self):
        where = f"{self.source}"
        pos = np.asarray(self.positions, dtype=np.float64)
        names = tuple(str(n) for n in self.joint_names)
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise ValueError(f"{where}: positions has shape {pos.shape}, expected (T, J, 3)")
        if pos.shape[1] != len(names):
            raise ValueError(f"{where}: positions has {pos.shape[1]} joints but joint_names has "
                             f"{len(names)}")
        if pos.shape[0] < 2:
            raise ValueError(f"{where}: positions has {pos.shape[0]} frame(s), need at least 2")
        if not np.isfinite(pos).all():
            bad = np.argwhere(~np.isfinite(pos).all(axis=(1, 2)))[:3, 0].tolist()
            raise ValueError(f"{where}: positions contains NaN or inf (frames {bad}...)")
        unknown = [n for n in names if n not in SMPL_JOINTS]
        if unknown:
            raise ValueError(f"{where}: joint_names {unknown} are not canonical SMPL names "
                             f"{list(SMPL_JOINTS)}; pass a mapping to rename them")
        if len(set(names)) != len(names):
            raise ValueError(f"{where}: joint_names has duplicates")
        fps = float(self.fps)
        if not 0 < fps <= MAX_FPS:
            raise ValueError(f"{where}: fps must be a positive number up to {MAX_FPS:g}, got {self.fps!r}")
        pos.setflags(write=False)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "fps", fps)

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]

    def joint(self, name: str) -> np.ndarray:
        """(T, 3) trajectory of one joint."""
        return self.positions[:, self.index(name)]

    def index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ValueError(f"{self.source}: motion {self.name!r} has no joint {name!r} "
                             f"(has {list(self.joint_names)})") from None

    def frames(self, start: int, stop: int, name: str | None = None) -> "HumanMotion":
        """A sub-clip [start, stop)."""
        return HumanMotion(name or self.name, self.fps, self.positions[start:stop],
                           self.joint_names, self.source)


def canonical_motion(name: str, fps: float, positions: np.ndarray, joint_names: Sequence[str],
                     source: str, mapping: Mapping[str, str] | None = None) -> HumanMotion:
    """Build a :class:`HumanMotion` from arrays in a source's own joint naming.

    Without ``mapping`` the names must already be canonical. With it, ``mapping`` renames source
    joints to canonical ones and joints it does not mention are dropped (e.g. fingers).
    """
    joint_names = [str(n) for n in joint_names]
    positions = np.asarray(positions)
    if positions.ndim != 3 or positions.shape[1] != len(joint_names):
        raise ValueError(f"{source}: positions has shape {positions.shape}, expected "
                         f"(T, {len(joint_names)}, 3) for {len(joint_names)} joint_names")
    if mapping is not None:
        absent = [k for k in mapping if k not in joint_names]
        if absent:
            raise ValueError(f"{source}: mapping names joints {absent} that the file does not have "
                             f"(it has {joint_names})")
        keep = [joint_names.index(k) for k in mapping]
        positions = positions[:, keep]
        joint_names = [mapping[joint_names[i]] for i in keep]
    return HumanMotion(name, fps, positions, tuple(joint_names), source)
