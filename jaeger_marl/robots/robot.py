"""The :class:`Robot`: a model factory plus the metadata every layer above needs."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import mujoco
import numpy as np


@dataclass(frozen=True, eq=False)
class Robot:
    """One humanoid: how to build its MjSpec, its joint order, agent groups, gains and limits.

    Arrays are in the robot's joint order (``joint_names``, MJCF depth-first order), which is also
    the actuator order. ``upper``/``lower`` name the joints each agent drives.
    """

    name: str
    spec_factory: Callable[[], mujoco.MjSpec]
    joint_names: tuple[str, ...]
    upper: tuple[str, ...]
    lower: tuple[str, ...]
    default_pose: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray
    velocity_limit: np.ndarray
    base_name: str
    feet: tuple[str, str]
    base_height: float
    decimation: int
    action_scale: float
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.joint_names)
        for attr in ("default_pose", "kp", "kd", "torque_limit", "velocity_limit"):
            value = np.asarray(getattr(self, attr), dtype=np.float64)
            if value.shape != (n,):
                raise ValueError(f"robot {self.name!r}: {attr} has shape {value.shape}, expected ({n},)")
            value.setflags(write=False)
            object.__setattr__(self, attr, value)
        unknown = sorted((set(self.upper) | set(self.lower)) - set(self.joint_names))
        if unknown:  # a typo in a group would otherwise only surface at the first upper_idx use
            raise ValueError(f"robot {self.name!r}: group joints not in the model: {unknown}")
        overlap = set(self.upper) & set(self.lower)
        if overlap:
            raise ValueError(f"robot {self.name!r}: joints in both groups: {sorted(overlap)}")
        missing = set(self.joint_names) - set(self.upper) - set(self.lower)
        if missing:
            raise ValueError(f"robot {self.name!r}: joints in no group: {sorted(missing)}")
        if self.decimation < 1:
            raise ValueError(f"robot {self.name!r}: decimation must be >= 1, got {self.decimation}")

    @property
    def num_dof(self) -> int:
        return len(self.joint_names)

    @cached_property
    def upper_idx(self) -> np.ndarray:
        """Indices of the upper-body joints in the robot's joint order."""
        return np.array([self.joint_names.index(n) for n in self.upper], dtype=np.int64)

    @cached_property
    def lower_idx(self) -> np.ndarray:
        """Indices of the lower-body joints in the robot's joint order."""
        return np.array([self.joint_names.index(n) for n in self.lower], dtype=np.int64)

    def spec(self) -> mujoco.MjSpec:
        """A fresh, editable spec of the robot alone (no ground)."""
        return self.spec_factory()

    @cached_property
    def joint_range(self) -> np.ndarray:
        """[num_dof, 2] joint limits in rad, read from the compiled model."""
        model = self.spec().compile()
        ids = [model.joint(n).id for n in self.joint_names]
        out = model.jnt_range[ids].copy()
        out.setflags(write=False)
        return out

    @cached_property
    def sim_dt(self) -> float:
        return float(self.spec().option.timestep)

    @property
    def policy_dt(self) -> float:
        return self.sim_dt * self.decimation

    def __repr__(self) -> str:
        return (f"Robot({self.name!r}, dof={self.num_dof}, upper={len(self.upper)}, "
                f"lower={len(self.lower)}, dt={self.sim_dt}x{self.decimation})")


def as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """``indices`` as a slice when they are consecutive (so indexing with them copies no gather
    index), else unchanged. The H1 and H1-2 joint groups are consecutive."""
    start = int(indices[0]) if indices.size else 0
    if np.array_equal(indices, np.arange(start, start + indices.size)):
        return slice(start, start + indices.size)
    return indices


def check_built_for(robot: Robot, built_for: Robot, what: str) -> None:
    """Raise ValueError naming ``what`` unless it, built for ``built_for``, serves ``robot``."""
    if built_for.name != robot.name:
        raise ValueError(f"{what} was built for robot {built_for.name!r}, not {robot.name!r}")
