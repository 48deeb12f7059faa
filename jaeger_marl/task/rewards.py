"""The reward: one table of named terms, weights from the paper, summed into the shared reward.

Tracking terms are the main-text table; penalties and regularisers are the appendix table. As in
legged_gym, every weight is multiplied by the policy step (0.02 s), so an episode's return does not
depend on the control rate. Where the paper's expression is ambiguous the legged_gym form is used:

- joint tracking: exp(-4 * mean_j |q_ref - q|) (HumanPlus' form; the mean keeps 9- and 12-joint
  groups on one scale); velocity tracking: exp(-4 * ||v_cmd - v||) on the planar base velocity in
  the heading frame and on the yaw rate.
- feet height: mean over feet of exp(-10 * |h_target - h|); h_target follows the gait clock in root
  mode (0 in stance, a 0.08 m sine arc in swing) and the reference motion's sole heights in pose mode.
- limits: count of joints beyond ``soft_limit`` of their position / velocity / torque limit.
- torque: sum tau^2; feet air time: legged_gym's sum((t_air - 0.25) * first_contact), only while a
  planar command is given; contact force: the force above ``max_contact_force`` x weight, squared and
  scaled to body weight; stumble: any foot with |F_xy| > 5 |F_z|; orientation: legged_gym's
  ||g_xy||^2 of the projected gravity (the paper's row mixes foot forces and root z, ambiguous).
- action smoothness: ||a_t - 2 a_{t-1} + a_{t-2}||^2 over all joints.
- alive / termination (not in the paper, off by default): 1 while up / 1 at a fall.

Each term's weighted per-step value is kept in ``task.reward_terms[name]`` for logging.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from .config import MODES

if TYPE_CHECKING:
    from .core import WbcTask


@dataclass(frozen=True)
class RewardTerm:
    name: str
    weight: float
    fn: Callable[["WbcTask"], np.ndarray]
    modes: tuple[str, ...] = MODES


def _exp_mean_abs(err: np.ndarray, scale: float) -> np.ndarray:
    return np.exp(-scale * np.abs(err).mean(axis=1))


def upper_dof_pos(t: "WbcTask") -> np.ndarray:
    up = t.robot.upper_idx
    return _exp_mean_abs(t.ref_dof[:, up] - t.sim.joint_pos[:, up], 4.0)


def lower_dof_pos(t: "WbcTask") -> np.ndarray:
    lo = t.robot.lower_idx
    return _exp_mean_abs(t.ref_dof[:, lo] - t.sim.joint_pos[:, lo], 4.0)


def feet_height(t: "WbcTask") -> np.ndarray:
    return np.exp(-10.0 * np.abs(t.ref_feet_height - t.feet_height)).mean(axis=1)


def linear_velocity(t: "WbcTask") -> np.ndarray:
    return np.exp(-4.0 * np.linalg.norm(t.command[:, :2] - t.base_lin_vel_heading, axis=1))


def angular_velocity(t: "WbcTask") -> np.ndarray:
    return np.exp(-4.0 * np.abs(t.command[:, 2] - t.sim.base_ang_vel[:, 2]))


def roll_pitch(t: "WbcTask") -> np.ndarray:
    return _exp_mean_abs(t.ref_roll_pitch - t.base_rpy[:, :2], 4.0)


def torque_limits(t: "WbcTask") -> np.ndarray:
    return (np.abs(t.sim.torque) > t.config.soft_limit * t.robot.torque_limit).sum(axis=1)


def dof_pos_limits(t: "WbcTask") -> np.ndarray:
    q = t.sim.joint_pos
    return ((q < t.soft_range[:, 0]) | (q > t.soft_range[:, 1])).sum(axis=1)


def dof_vel_limits(t: "WbcTask") -> np.ndarray:
    return (np.abs(t.sim.joint_vel) > t.config.soft_limit * t.robot.velocity_limit).sum(axis=1)


def dof_acc(t: "WbcTask") -> np.ndarray:
    return np.square(t.sim.joint_acc).sum(axis=1)


def lower_action_rate(t: "WbcTask") -> np.ndarray:
    lo = t.robot.lower_idx
    return np.square(t.actions[:, lo] - t.prev_actions[:, lo]).sum(axis=1)


def upper_action_rate(t: "WbcTask") -> np.ndarray:
    up = t.robot.upper_idx
    return np.square(t.actions[:, up] - t.prev_actions[:, up]).sum(axis=1)


def action_smoothness(t: "WbcTask") -> np.ndarray:
    return np.square(t.actions - 2.0 * t.prev_actions + t.prev_prev_actions).sum(axis=1)


def torque(t: "WbcTask") -> np.ndarray:
    return np.square(t.sim.torque).sum(axis=1)


def feet_air_time(t: "WbcTask") -> np.ndarray:
    moving = np.linalg.norm(t.command[:, :2], axis=1) > 0.1
    return ((t.air_time_at_touchdown - t.config.air_time_target) * t.first_contact).sum(axis=1) * moving


def feet_contact_force(t: "WbcTask") -> np.ndarray:
    excess = np.linalg.norm(t.sim.foot_force, axis=2) - t.config.max_contact_force * t.weight
    return np.square(np.maximum(excess, 0.0) / t.weight).sum(axis=1)


def stumble(t: "WbcTask") -> np.ndarray:
    f = t.sim.foot_force
    return (np.linalg.norm(f[:, :, :2], axis=2) > 5.0 * np.abs(f[:, :, 2])).any(axis=1)


def orientation(t: "WbcTask") -> np.ndarray:
    return np.square(t.projected_gravity[:, :2]).sum(axis=1)


def alive(t: "WbcTask") -> np.ndarray:
    return ~t.terminated


def termination(t: "WbcTask") -> np.ndarray:
    return t.terminated & ~t.sim.diverged  # a physics blow-up is not the policy's fall


REWARD_TERMS: tuple[RewardTerm, ...] = (
    # Tracking (main text): upper body
    RewardTerm("upper_dof_pos", 20.0, upper_dof_pos),
    # Tracking: lower body (joint tracking only where a lower reference exists: pose mode)
    RewardTerm("lower_dof_pos", 100.0, lower_dof_pos, modes=("pose",)),
    RewardTerm("feet_height", 100.0, feet_height),
    RewardTerm("linear_velocity", 20.0, linear_velocity),
    RewardTerm("angular_velocity", 20.0, angular_velocity),
    RewardTerm("roll_pitch", 1.0, roll_pitch),
    # Penalties (appendix)
    RewardTerm("torque_limits", -10.0, torque_limits),
    RewardTerm("dof_pos_limits", -10.0, dof_pos_limits),
    RewardTerm("dof_vel_limits", -10.0, dof_vel_limits),
    # Regularisation (appendix)
    RewardTerm("dof_acc", -3e-8, dof_acc),
    RewardTerm("lower_action_rate", -20.0, lower_action_rate),
    RewardTerm("upper_action_rate", -5.0, upper_action_rate),
    RewardTerm("action_smoothness", -10.0, action_smoothness),
    RewardTerm("torque", -1e-4, torque),
    RewardTerm("feet_air_time", 10000.0, feet_air_time, modes=("root",)),
    RewardTerm("feet_contact_force", -10.0, feet_contact_force),
    RewardTerm("stumble", -0.00125, stumble),
    RewardTerm("orientation", -200.0, orientation),
    # Not in the paper (weight 0 = off): unitree_rl_gym's alive bonus and legged_gym's
    # termination penalty, for short runs where survival must pay from the first iteration.
    RewardTerm("alive", 0.0, alive),
    RewardTerm("termination", 0.0, termination),
)

REWARD_NAMES = tuple(term.name for term in REWARD_TERMS)


def active_terms(mode: str, overrides: dict[str, float]) -> tuple[RewardTerm, ...]:
    """The terms of ``mode`` with weight overrides applied; a zero weight drops a term."""
    unknown = sorted(set(overrides) - set(REWARD_NAMES))
    if unknown:
        raise ValueError(f"reward_weights: unknown term(s) {unknown}; terms are {list(REWARD_NAMES)}")
    terms = []
    for term in REWARD_TERMS:
        weight = float(overrides.get(term.name, term.weight))
        if mode in term.modes and weight != 0.0:
            terms.append(RewardTerm(term.name, weight, term.fn, term.modes))
    return tuple(terms)
