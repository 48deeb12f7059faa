"""Task configuration: one dataclass whose defaults are the paper's values (appendix tables)."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping, Optional

import numpy as np

from ..sim.randomization import Randomization

MODES = ("root", "pose")
CLIP_SETS = ("all", "train", "eval")
# What an action may span, in action units (PD target = default + action_scale * action): "unit",
# [-1, 1] within the joint range (0.25 rad around the default pose for the built-in robots), or
# "joint_range", the whole joint range, so that a PD target can reach every reference angle.
ACTION_BOUNDS = ("unit", "joint_range")
# Durations, periods and limits that only make sense above zero (a zero gait period divides).
POSITIVE = ("episode_length_s", "command_resample_s", "gait_period", "max_roll_pitch",
            "max_contact_force", "soft_limit")

# A scalar field's annotation -> the values it accepts (numpy scalars too), the type it stores.
SCALAR_TYPES = {"float": (numbers.Real, float, "a real number"),
                "int": (numbers.Integral, int, "an integer"),
                "bool": ((bool, np.bool_), bool, "a bool")}


@dataclass
class TaskConfig:
    """Everything the task core needs besides the robot. Unknown keys are rejected by name."""

    mode: str = "root"
    episode_length_s: float = 20.0
    action_bounds: str = "unit"  # see ACTION_BOUNDS
    lower_history: int = 15  # steps of per-step observation the lower agent sees
    upper_history: int = 3
    # Root-mode commands (paper: training and evaluation ranges), resampled every interval.
    lin_vel_x: tuple[float, float] = (-0.5, 1.0)
    lin_vel_y: tuple[float, float] = (-0.5, 0.5)
    yaw_rate: tuple[float, float] = (-0.5, 0.5)
    command_resample_s: float = 10.0
    standing_probability: float = 0.1  # fraction of resampled commands that are "stand still"
    # Gait clock (root mode): period and swing target as unitree_rl_gym's H1 (0.8 s, 0.08 m).
    gait_period: float = 0.8
    stance_fraction: float = 0.55
    swing_height: float = 0.08
    # References and curriculum knobs.
    amplitude_scale: float = 1.0  # reference = default + scale * (clip - default)
    hold_upper_default: bool = False  # stage 1: upper body held at the default pose
    motion_library: Optional[str] = None  # path to a MotionLibrary .npz; None = procedural clips
    procedural_clips: int = 32
    # Which clips: "all", or a seeded split of them, "train" or the held-out "eval" (evaluation
    # set of the paper's protocol); holdout_fraction of the clips are held out.
    clips: str = "all"
    holdout_fraction: float = 0.2
    # Observation scales (unitree_rl_gym): angular velocity, joint velocity, velocity commands.
    ang_vel_scale: float = 0.25
    dof_pos_scale: float = 1.0
    dof_vel_scale: float = 0.05
    lin_vel_scale: float = 2.0
    # Terminations.
    max_roll_pitch: float = 0.8  # rad
    min_base_height: float = 0.5  # pelvis above the lower sole, as a fraction of standing height
    # Reward shaping parameters (legged_gym conventions).
    soft_limit: float = 0.95  # fraction of joint / velocity / torque limits that counts as "at limit"
    air_time_target: float = 0.25
    max_contact_force: float = 1.5  # multiple of robot weight before the contact-force penalty acts
    reward_weights: dict[str, float] = field(default_factory=dict)  # overrides by term name
    # Simulation.
    randomization: Any = "paper"  # "paper", "off", a Randomization, or a dict of overrides
    terrain: str = "flat"
    terrain_seed: int = 0  # the rough heightfield's; the same in every env built with it
    nthread: int = 1

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.action_bounds not in ACTION_BOUNDS:
            raise ValueError(f"action_bounds must be one of {ACTION_BOUNDS}, got {self.action_bounds!r}")
        for name in ("lower_history", "upper_history"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        # A NaN or inf here would reach every observation or reward without the physics diverging.
        for f in fields(self):
            if f.type == "float" and not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"{f.name} must be finite, got {getattr(self, f.name)}")
        for name in ("lin_vel_x", "lin_vel_y", "yaw_rate"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name}: invalid range {(lo, hi)} (finite, low <= high)")
        for name in POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.standing_probability <= 1.0:
            raise ValueError(f"standing_probability must be in [0, 1], got {self.standing_probability}")
        if not 0.0 <= self.stance_fraction < 1.0:  # a swing phase of 1 - stance_fraction of the period
            raise ValueError(f"stance_fraction must be in [0, 1): each foot needs a swing phase, "
                             f"got {self.stance_fraction}")
        bad = {k: v for k, v in self.reward_weights.items()
               if not isinstance(v, numbers.Real) or not math.isfinite(v)}
        if bad:
            raise ValueError(f"reward_weights must be finite numbers, got {bad}")
        if self.clips not in CLIP_SETS:
            raise ValueError(f"clips must be one of {CLIP_SETS}, got {self.clips!r}")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction}")
        check_amplitude_scale(self.amplitude_scale)
        self.randomization = resolve_randomization(self.randomization)

    def __setattr__(self, name: str, value) -> None:
        """A scalar field is stored as exactly its annotated Python type, at construction and on
        every later assignment. The compiled kernels are specialised on their arguments' types:
        ``amplitude_scale=1`` or a numpy float would otherwise compile new kernels (a stall of
        about 7 s) and add them to the cache."""
        known = self.__dataclass_fields__.get(name)
        if known is not None and known.type in SCALAR_TYPES:
            accepted, stored, what = SCALAR_TYPES[known.type]
            if not isinstance(value, accepted) or (stored is not bool and isinstance(value, bool)):
                raise TypeError(f"{name} must be {what}, got {value!r}")
            value = stored(value)
        super().__setattr__(name, value)

    @classmethod
    def from_kwargs(cls, **kwargs) -> "TaskConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise TypeError(f"unknown task option(s) {unknown}; valid options: {sorted(known)}")
        return cls(**kwargs)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["randomization"] = asdict(self.randomization)
        return out


def check_amplitude_scale(value: float) -> None:
    """Between the default pose (0) and the clip (1): beyond 1 the references and pose-mode start
    poses leave the joint range (H1's default library at 2: by up to 0.70 rad) and squats sink
    below the fall height."""
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"amplitude_scale must be in [0, 1], got {value}")


def resolve_randomization(value) -> Randomization:
    if isinstance(value, Randomization):
        return value
    if value in (None, "off", False):
        return Randomization.off()
    if value in ("paper", True):
        return Randomization()
    if isinstance(value, Mapping):
        known = {f.name for f in fields(Randomization)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise TypeError(f"unknown randomization option(s) {unknown}; valid: {sorted(known)}")
        return Randomization(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
    raise ValueError(f"randomization must be 'paper', 'off', a Randomization or a dict, got {value!r}")
