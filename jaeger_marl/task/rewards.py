"""The reward: one table of named terms, weights from the paper, summed into the shared reward.

Tracking terms are the main-text table; penalties and regularisers are the appendix table. As in
legged_gym, every weight is multiplied by the policy step (0.02 s), so an episode's return does not
depend on the control rate. Where the paper's expression is ambiguous the legged_gym form is used:

- joint tracking: exp(-4 * mean_j |q_ref - q|) (HumanPlus' form; the mean keeps 9- and 12-joint
  groups on one scale); velocity tracking: exp(-4 * ||v_cmd - v||) on the planar base velocity in
  the heading frame and on the yaw rate.
- feet height: mean over feet of exp(-10 * |h_target - h|), h the sole's height above the terrain
  under it; h_target follows the gait clock in root mode (0 in stance, a 0.08 m sine arc in swing)
  and the reference motion's sole heights in pose mode.
- limits: count of joints beyond ``soft_limit`` of their position / velocity / torque limit.
- torque: sum tau^2; feet air time: legged_gym's sum((t_air - target) * first_contact) with the
  paper's 0.25 s target (legged_gym's is 0.5 s), only while a planar command is given; contact
  force: the force above ``max_contact_force`` x weight, squared and scaled to body weight;
  stumble: any foot with |F_xy| > 5 |F_z|; orientation: legged_gym's ||g_xy||^2 of the projected
  gravity (the paper's row mixes foot forces and root z, ambiguous).
- action smoothness: ||a_t - 2 a_{t-1} + a_{t-2}||^2 over all joints.
- alive / termination (not in the paper, off by default): 1 while up / 1 at a fall.

Each term's weighted per-step value is kept in ``task.reward_terms[name]`` for logging. The
expressions are :func:`score` below, compiled with numba and run by the task's step kernel
(``kernels.after_step``: why compiled is explained there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numba import njit

from .config import MODES


@dataclass(frozen=True)
class RewardTerm:
    name: str
    weight: float
    modes: tuple[str, ...] = MODES


REWARD_TERMS: tuple[RewardTerm, ...] = (
    # Tracking (main text): upper body
    RewardTerm("upper_dof_pos", 20.0),
    # Tracking: lower body (joint tracking only where a lower reference exists: pose mode)
    RewardTerm("lower_dof_pos", 100.0, modes=("pose",)),
    RewardTerm("feet_height", 100.0),
    RewardTerm("linear_velocity", 20.0),
    RewardTerm("angular_velocity", 20.0),
    RewardTerm("roll_pitch", 1.0),
    # Penalties (appendix)
    RewardTerm("torque_limits", -10.0),
    RewardTerm("dof_pos_limits", -10.0),
    RewardTerm("dof_vel_limits", -10.0),
    # Regularisation (appendix)
    RewardTerm("dof_acc", -3e-8),
    RewardTerm("lower_action_rate", -20.0),
    RewardTerm("upper_action_rate", -5.0),
    RewardTerm("action_smoothness", -10.0),
    RewardTerm("torque", -1e-4),
    RewardTerm("feet_air_time", 10000.0, modes=("root",)),
    RewardTerm("feet_contact_force", -10.0),
    RewardTerm("stumble", -0.00125),
    RewardTerm("orientation", -200.0),
    # Not in the paper (weight 0 = off): unitree_rl_gym's alive bonus and legged_gym's
    # termination penalty, for short runs where survival must pay from the first iteration.
    RewardTerm("alive", 0.0),
    RewardTerm("termination", 0.0),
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
            terms.append(RewardTerm(term.name, weight, term.modes))
    return tuple(terms)


# Row of each term in the task's term values: compile-time constants of the kernel.
(UPPER_DOF_POS, LOWER_DOF_POS, FEET_HEIGHT, LINEAR_VELOCITY, ANGULAR_VELOCITY, ROLL_PITCH,
 TORQUE_LIMITS, DOF_POS_LIMITS, DOF_VEL_LIMITS, DOF_ACC, LOWER_ACTION_RATE, UPPER_ACTION_RATE,
 ACTION_SMOOTHNESS, TORQUE, FEET_AIR_TIME, FEET_CONTACT_FORCE, STUMBLE, ORIENTATION, ALIVE,
 TERMINATION) = (REWARD_NAMES.index(name) for name in (
    "upper_dof_pos", "lower_dof_pos", "feet_height", "linear_velocity", "angular_velocity",
    "roll_pitch", "torque_limits", "dof_pos_limits", "dof_vel_limits", "dof_acc",
    "lower_action_rate", "upper_action_rate", "action_smoothness", "torque", "feet_air_time",
    "feet_contact_force", "stumble", "orientation", "alive", "termination"))


@njit(cache=True)
def _tracking(ref, actual, joints, w):
    """exp(-4 mean_j |ref - actual|) over ``joints`` of world ``w``."""
    err = 0.0
    for j in joints:
        err += abs(ref[w, j] - actual[w, j])
    return math.exp(-4.0 * err / joints.shape[0])


@njit(cache=True)
def _rate(a, b, joints, w):
    total = 0.0
    for j in joints:
        total += (a[w, j] - b[w, j]) ** 2
    return total


@njit(cache=True, inline="always")
def score(c, out):
    """Every term's value before weight x dt, into ``out[row, world]``. ``c`` is the task's
    :class:`~jaeger_marl.task.kernels.TaskArrays`, taken once for all worlds: a call per world
    would copy it (and count references to its 90 arrays) every time."""
    d = c.joint_pos.shape[1]
    for w in range(out.shape[1]):
        out[UPPER_DOF_POS, w] = _tracking(c.ref_dof, c.joint_pos, c.upper_idx, w)
        out[LOWER_DOF_POS, w] = _tracking(c.ref_dof, c.joint_pos, c.lower_idx, w)
        lift = (c.foot_pos[w, 0, 2] - c.foot_ground[w, 0], c.foot_pos[w, 1, 2] - c.foot_ground[w, 1])
        out[FEET_HEIGHT, w] = 0.5 * (math.exp(-10.0 * abs(c.ref_feet_height[w, 0] - lift[0]))
                                  + math.exp(-10.0 * abs(c.ref_feet_height[w, 1] - lift[1])))
        out[LINEAR_VELOCITY, w] = math.exp(-4.0 * math.hypot(c.command[w, 0] - c.base_lin_vel_heading[w, 0],
                                                          c.command[w, 1] - c.base_lin_vel_heading[w, 1]))
        out[ANGULAR_VELOCITY, w] = math.exp(-4.0 * abs(c.command[w, 2] - c.base_ang_vel[w, 2]))
        out[ROLL_PITCH, w] = math.exp(-4.0 * 0.5 * (abs(c.ref_roll_pitch[w, 0] - c.base_rpy[w, 0])
                                                 + abs(c.ref_roll_pitch[w, 1] - c.base_rpy[w, 1])))
        torque_limits = pos_limits = vel_limits = 0
        acc = smooth = torque = 0.0
        for j in range(d):
            q = c.joint_pos[w, j]
            torque_limits += abs(c.torque[w, j]) > c.torque_soft_limit[j]
            pos_limits += q < c.soft_range[j, 0] or q > c.soft_range[j, 1]
            vel_limits += abs(c.joint_vel[w, j]) > c.velocity_soft_limit[j]
            acc += c.joint_acc[w, j] ** 2
            smooth += (c.actions[w, j] - 2.0 * c.prev_actions[w, j] + c.prev_prev_actions[w, j]) ** 2
            torque += c.torque[w, j] ** 2
        out[TORQUE_LIMITS, w], out[DOF_POS_LIMITS, w] = torque_limits, pos_limits
        out[DOF_VEL_LIMITS, w] = vel_limits
        out[DOF_ACC, w], out[ACTION_SMOOTHNESS, w], out[TORQUE, w] = acc, smooth, torque
        out[LOWER_ACTION_RATE, w] = _rate(c.actions, c.prev_actions, c.lower_idx, w)
        out[UPPER_ACTION_RATE, w] = _rate(c.actions, c.prev_actions, c.upper_idx, w)
        air = contact_force = 0.0
        stumble = False
        for foot in range(2):
            f = c.foot_force[w, foot]
            air += (c.air_time_at_touchdown[w, foot] - c.air_time_target) * c.first_contact[w, foot]
            in_weights = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2) / c.weight[w]
            contact_force += max(in_weights - c.max_contact_force, 0.0) ** 2
            stumble |= math.hypot(f[0], f[1]) > 5.0 * abs(f[2])
        moving = math.hypot(c.command[w, 0], c.command[w, 1]) > 0.1
        out[FEET_AIR_TIME, w] = air if moving else 0.0
        out[FEET_CONTACT_FORCE, w] = contact_force
        out[STUMBLE, w] = stumble
        out[ORIENTATION, w] = c.projected_gravity[w, 0] ** 2 + c.projected_gravity[w, 1] ** 2
        out[ALIVE, w] = not c.terminated[w]
        out[TERMINATION, w] = c.terminated[w] and not c.diverged[w]  # a physics blow-up is not a fall
