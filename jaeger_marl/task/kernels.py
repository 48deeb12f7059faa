"""The task's per-step work around the physics, compiled with numba.

Why compiled: the same work in numpy is a few hundred calls on arrays of one to a few dozen
elements. At one world (the PettingZoo env) that took about 2.5 times the physics step. Here a
step is a few calls, each one pass over the worlds with scalar arithmetic and no temporaries.

Every kernel reads and writes the task's preallocated arrays in place. The arrays travel in one
:class:`TaskArrays`, bound once when the task is built and held by reference
(:func:`jaeger_marl.held.hold`), so a call passes one pointer. The task therefore never rebinds an
array it has handed over.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ..sim.kernels import all_finite
from .rewards import score


class TaskArrays(NamedTuple):
    """Everything the kernels read or write; ``[N, ...]`` arrays are per world."""

    # Simulator views (BatchSim updates them in place every step)
    base_pos: np.ndarray  # [N, 3]
    base_quat: np.ndarray  # [N, 4] wxyz
    base_lin_vel_world: np.ndarray  # [N, 3]
    base_lin_vel: np.ndarray  # [N, 3] base frame
    base_ang_vel: np.ndarray  # [N, 3] base frame
    joint_pos: np.ndarray  # [N, d]
    joint_vel: np.ndarray
    joint_acc: np.ndarray
    torque: np.ndarray
    foot_pos: np.ndarray  # [N, 2, 3]
    foot_force: np.ndarray  # [N, 2, 3]
    foot_contact: np.ndarray  # [N, 2]
    foot_ground: np.ndarray  # [N, 2] the terrain's height under each sole
    diverged: np.ndarray  # [N]
    friction: np.ndarray  # [N]
    mass_scale: np.ndarray  # [N, nbody - 1]
    base_com_offset: np.ndarray  # [N, 3]
    kp_scale: np.ndarray  # [N, d]
    kd_scale: np.ndarray
    delay_substeps: np.ndarray  # [N] int
    weight: np.ndarray  # [N] the robot's weight under the world's masses (N); foot forces are read in it
    # Robot
    default_pose: np.ndarray  # [d]
    upper_idx: np.ndarray
    lower_idx: np.ndarray
    soft_range: np.ndarray  # [d, 2] soft joint limits
    torque_soft_limit: np.ndarray  # [d]
    velocity_soft_limit: np.ndarray  # [d]
    action_low: np.ndarray  # [d] action bounds
    action_high: np.ndarray
    # Motion library, flattened over clips
    clip_start: np.ndarray  # [K] first frame of each clip
    clip_length: np.ndarray  # [K] frames
    clip_fps: np.ndarray  # [K]
    clip_duration: np.ndarray  # [K] s
    frame_dof_pos: np.ndarray  # [T, d]
    frame_lin_vel_heading: np.ndarray  # [T, 2]
    frame_yaw_rate: np.ndarray  # [T]
    frame_roll_pitch: np.ndarray  # [T, 2]
    frame_sole_height: np.ndarray  # [T, 2]
    # Task state
    everyone: np.ndarray  # [N] 0 .. N - 1
    clip: np.ndarray  # [N]
    clip_time: np.ndarray
    gait_phase: np.ndarray
    steps: np.ndarray
    command: np.ndarray  # [N, 3] vx, vy, yaw rate
    ref_dof: np.ndarray  # [N, d]
    ref_roll_pitch: np.ndarray  # [N, 2]
    ref_feet_height: np.ndarray  # [N, 2]
    actions: np.ndarray  # [N, d]
    prev_actions: np.ndarray
    prev_prev_actions: np.ndarray
    air_time: np.ndarray  # [N, 2]
    air_time_at_touchdown: np.ndarray
    first_contact: np.ndarray
    last_contact: np.ndarray
    due: np.ndarray  # [N] a new command is due (root mode)
    ended: np.ndarray  # [N] the upper-body clip has ended (root mode)
    targets: np.ndarray  # [N, d] PD targets for the simulator
    # Outputs
    base_rpy: np.ndarray  # [N, 3]
    projected_gravity: np.ndarray  # [N, 3]
    base_lin_vel_heading: np.ndarray  # [N, 2]
    step_obs: np.ndarray  # [N, obs_dim] float32
    history: np.ndarray  # [N, 2 * steps, obs_dim] float32 ring, written twice (see core)
    state: np.ndarray  # [N, state_dim] float32
    terminated: np.ndarray  # [N]
    truncated: np.ndarray
    term_values: np.ndarray  # [terms, N] weighted
    reward: np.ndarray  # [N]
    episode_return: np.ndarray
    info_values: np.ndarray  # [N, active terms + 2] the active term values, diverged, step (infos)
    active_rows: np.ndarray  # [active terms] their rows of term_values
    # Constants
    pose_mode: bool
    obs_scales: np.ndarray  # ang_vel, lin_vel, dof_pos, dof_vel
    term_scale: np.ndarray  # [terms] weight x dt, 0 for inactive terms
    physics_dt: float
    policy_dt: float
    action_scale: float  # rad per action unit
    gait_period: float  # s
    resample_every: int  # policy steps between root-mode commands
    stance_fraction: float
    swing_height: float
    max_roll_pitch: float  # rad
    min_height: float  # m of pelvis above the lower sole
    max_steps: int
    clock_tolerance: float  # s
    air_time_target: float
    max_contact_force: float  # in the world's robot weights


NOT_FINITE, NOTHING_DUE, COMMANDS_DUE = -1, 0, 1  # what prepare_step reports


@njit(cache=True)
def prepare_step(holder, requested, hold_upper):
    """Everything before the physics, in one call (each call costs its dispatch):

    - the actions: shift the action history, store ``requested`` clipped to the action bounds
      (upper body zeroed while held), write the PD targets;
    - the clocks: one policy step on every world's step count, clip time and gait phase. In root
      mode also flag (``due``, ``ended``) the worlds due a new command and those whose clip has
      ended (their upper-body reference moves on to a new clip). Nothing in the physics step reads
      them, so they may move before it.

    Returns NOT_FINITE, changing nothing, if any requested value is not finite; otherwise
    COMMANDS_DUE if any world is flagged, else NOTHING_DUE.
    """
    t = holder.arrays
    if not all_finite(requested):
        return NOT_FINITE
    n, d = requested.shape
    flagged = False
    for w in range(n):
        for j in range(d):
            t.prev_prev_actions[w, j] = t.prev_actions[w, j]
            t.prev_actions[w, j] = t.actions[w, j]
            t.actions[w, j] = min(max(requested[w, j], t.action_low[j]), t.action_high[j])
        if hold_upper:
            for j in t.upper_idx:
                t.actions[w, j] = 0.0
        for j in range(d):
            t.targets[w, j] = t.default_pose[j] + t.action_scale * t.actions[w, j]
        t.steps[w] += 1
        t.clip_time[w] += t.policy_dt
        t.gait_phase[w] = (t.gait_phase[w] + t.policy_dt / t.gait_period) % 1.0
        t.due[w] = not t.pose_mode and t.steps[w] % t.resample_every == 0
        t.ended[w] = not t.pose_mode and t.clip_time[w] > t.clip_duration[t.clip[w]]
        flagged |= t.due[w] or t.ended[w]
    return COMMANDS_DUE if flagged else NOTHING_DUE


@njit(cache=True)
def after_step(holder, amplitude_scale, hold_upper, slot):
    """Everything after the physics and the command updates: references, feet, observation (also
    into history ring ``slot``) and critic state, terminations, reward terms and reward."""
    t = holder.arrays
    everyone = t.everyone
    _references(t, everyone, amplitude_scale, hold_upper)
    _feet(t)
    _observe(t, everyone)
    steps = t.history.shape[1] // 2
    for w in everyone:
        t.history[w, slot] = t.history[w, slot + steps] = t.step_obs[w]
    _done(t)
    score(t, t.term_values)
    for w in everyone:
        t.reward[w] = 0.0
        if t.diverged[w]:  # reset mid-step by the simulator: nothing to score
            t.term_values[:, w] = 0.0
            continue
        for k in range(t.term_values.shape[0]):
            t.term_values[k, w] *= t.term_scale[k]
            t.reward[w] += t.term_values[k, w]
        t.episode_return[w] += t.reward[w]
    _record_info(t, everyone)


@njit(cache=True)
def after_reset(holder, ids, amplitude_scale, hold_upper):
    """The first step of an episode in the worlds ``ids``, whose simulator, clip and command are
    already reset: clocks, feet, flags and rewards start from zero (no stale per-term values in
    the first infos); the action history is the start pose in action units, clipped to the
    bounds, since the servos hold that pose until the first action arrives (the default pose, 0,
    in root mode); references, observation and critic state; the whole history is this first
    observation (nothing leaks from the last episode)."""
    t = holder.arrays
    for w in ids:
        t.gait_phase[w] = 0.0
        t.steps[w] = 0
        for j in range(t.default_pose.shape[0]):
            held = (t.joint_pos[w, j] - t.default_pose[j]) / t.action_scale
            t.actions[w, j] = min(max(held, t.action_low[j]), t.action_high[j])
        t.prev_actions[w] = t.prev_prev_actions[w] = t.actions[w]
        t.air_time[w] = 0.0
        t.last_contact[w] = True
        t.terminated[w] = t.truncated[w] = False
        t.episode_return[w] = t.reward[w] = 0.0
        t.term_values[:, w] = 0.0
    _references(t, ids, amplitude_scale, hold_upper)
    _observe(t, ids)
    for w in ids:
        for k in range(t.history.shape[1]):
            t.history[w, k] = t.step_obs[w]
    _record_info(t, ids)


@njit(cache=True)
def record_info(holder, worlds):
    """The infos' row of ``worlds`` from the task's state, as a step writes it (after a restore:
    snapshots before 2026-12-24 lack the row)."""
    _record_info(holder.arrays, worlds)


@njit(cache=True, inline="always")
def _record_info(t, worlds):
    """Each world's info values in one row, which every front-end reads: a one-world info dict is
    then one ``tolist`` of it, where reading the values one by one cost several µs after a physics
    step, and the TorchRL env's info leaves are column copies of it."""
    active = t.active_rows.shape[0]
    for w in worlds:
        for i in range(active):
            t.info_values[w, i] = t.term_values[t.active_rows[i], w]
        t.info_values[w, active] = t.diverged[w]
        t.info_values[w, active + 1] = t.steps[w]


# The passes below take the whole TaskArrays once and loop over the worlds inside: a call per
# world would copy the tuple (and count references to its arrays) every time. They are inlined
# into the kernels (numba IR inlining): at one world a step's last kernel took 3.4 µs so, 4.8 µs
# as separate calls.

@njit(cache=True, inline="always")
def _references(t, worlds, amplitude_scale, hold_upper):
    """Reference joints (default + scale * (clip - default)), roll/pitch and feet heights at the
    clip time; in pose mode also the velocity commands, read from the clip. In root mode the
    feet-height targets follow the gait clock: 0 in stance, a sine arc in swing, 0 while the
    command is stand-still. The interpolation is ``MotionLibrary.sample``'s (numpy, used off the
    hot path); the tests hold the two equal."""
    for w in worlds:
        clip = t.clip[w]
        f = min(max(t.clip_time[w] * t.clip_fps[clip], 0.0), t.clip_length[clip] - 1.0)
        i0 = int(math.floor(f))
        a = f - i0
        i1 = t.clip_start[clip] + min(i0 + 1, t.clip_length[clip] - 1)
        i0 += t.clip_start[clip]
        q0 = t.default_pose
        for j in range(q0.shape[0]):
            value = t.frame_dof_pos[i0, j] * (1.0 - a) + t.frame_dof_pos[i1, j] * a
            t.ref_dof[w, j] = q0[j] + amplitude_scale * (value - q0[j])
        if hold_upper:
            for j in t.upper_idx:
                t.ref_dof[w, j] = q0[j]
        if t.pose_mode:
            b = 1.0 - a
            for i in range(2):
                t.command[w, i] = t.frame_lin_vel_heading[i0, i] * b + t.frame_lin_vel_heading[i1, i] * a
                t.ref_roll_pitch[w, i] = t.frame_roll_pitch[i0, i] * b + t.frame_roll_pitch[i1, i] * a
                t.ref_feet_height[w, i] = t.frame_sole_height[i0, i] * b + t.frame_sole_height[i1, i] * a
            t.command[w, 2] = t.frame_yaw_rate[i0] * b + t.frame_yaw_rate[i1] * a
            continue
        for j in t.lower_idx:
            t.ref_dof[w, j] = 0.0
        t.ref_roll_pitch[w, 0] = t.ref_roll_pitch[w, 1] = 0.0
        standing = max(abs(t.command[w, 0]), abs(t.command[w, 1]), abs(t.command[w, 2])) < 0.1
        for foot in range(2):
            swing = ((t.gait_phase[w] + 0.5 * foot) % 1.0 - t.stance_fraction) / (1.0 - t.stance_fraction)
            lifted = swing > 0.0 and not standing
            arc = t.swing_height * math.sin(math.pi * min(swing, 1.0))
            t.ref_feet_height[w, foot] = arc if lifted else 0.0


@njit(cache=True, inline="always")
def _feet(t):
    """legged_gym's air-time bookkeeping; a contact counts if seen this step or the last."""
    for w in range(t.air_time.shape[0]):
        for foot in range(2):
            touching = t.foot_contact[w, foot] or t.last_contact[w, foot]
            t.first_contact[w, foot] = t.air_time[w, foot] > 0.0 and touching
            t.air_time[w, foot] += t.policy_dt
            t.air_time_at_touchdown[w, foot] = t.air_time[w, foot]
            if touching:
                t.air_time[w, foot] = 0.0
            t.last_contact[w, foot] = t.foot_contact[w, foot]


@njit(cache=True, inline="always")
def _observe(t, worlds):
    """Base orientation terms (``jaeger_marl.math``'s formulas, which the tests hold equal), the
    per-step observation (layout: core's docstring) and the critic state of ``worlds``."""
    for w in worlds:
        qw, qx, qy, qz = t.base_quat[w, 0], t.base_quat[w, 1], t.base_quat[w, 2], t.base_quat[w, 3]
        g = t.projected_gravity[w]
        g[0] = 2.0 * (qw * qy - qx * qz)
        g[1] = -2.0 * (qy * qz + qw * qx)
        g[2] = 2.0 * (qx * qx + qy * qy) - 1.0
        rpy = t.base_rpy[w]
        rpy[0] = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        rpy[1] = math.asin(min(1.0, max(-1.0, 2.0 * (qw * qy - qz * qx))))
        rpy[2] = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        c, s = math.cos(rpy[2]), math.sin(rpy[2])
        vx, vy = t.base_lin_vel_world[w, 0], t.base_lin_vel_world[w, 1]
        t.base_lin_vel_heading[w, 0] = c * vx + s * vy
        t.base_lin_vel_heading[w, 1] = -s * vx + c * vy

        ang_scale, lin_scale = t.obs_scales[0], t.obs_scales[1]
        pos_scale, vel_scale = t.obs_scales[2], t.obs_scales[3]
        d = t.default_pose.shape[0]
        o = t.step_obs[w]
        for i in range(3):
            o[i] = t.base_ang_vel[w, i] * ang_scale
            o[3 + i] = g[i]
        o[6] = t.command[w, 0] * lin_scale
        o[7] = t.command[w, 1] * lin_scale
        o[8] = t.command[w, 2] * ang_scale
        if t.pose_mode:
            o[9] = t.ref_roll_pitch[w, 0]
            o[10] = t.ref_roll_pitch[w, 1]
        else:
            o[9] = math.sin(2.0 * math.pi * t.gait_phase[w])
            o[10] = math.cos(2.0 * math.pi * t.gait_phase[w])
        for j in range(d):
            o[11 + j] = (t.joint_pos[w, j] - t.default_pose[j]) * pos_scale
            o[11 + d + j] = t.joint_vel[w, j] * vel_scale
            o[11 + 2 * d + j] = t.actions[w, j]
            o[11 + 3 * d + j] = t.ref_dof[w, j]

        st = t.state[w]
        k = o.shape[0]
        st[:k] = o
        for i in range(3):
            st[k + i] = t.base_lin_vel[w, i] * lin_scale
        k += 3
        st[k] = t.friction[w]
        k += 1
        nb = t.mass_scale.shape[1]
        st[k:k + nb] = t.mass_scale[w]
        k += nb
        st[k:k + 3] = t.base_com_offset[w]
        k += 3
        st[k:k + d] = t.kp_scale[w]
        k += d
        st[k:k + d] = t.kd_scale[w]
        k += d
        for foot in range(2):
            for i in range(3):
                st[k] = t.foot_force[w, foot, i] / t.weight[w]
                k += 1
        st[k] = t.delay_substeps[w] * t.physics_dt


@njit(cache=True, inline="always")
def _done(t):
    """Terminated: tilted beyond ``max_roll_pitch``, pelvis less than ``min_height`` above the lower
    sole, or diverged. Truncated (only if not terminated): the episode length is reached, or in pose
    mode the clip has ended (``clock_tolerance`` absorbs the rounding of the summed clip time)."""
    for w in range(t.terminated.shape[0]):
        tilted = abs(t.base_rpy[w, 0]) > t.max_roll_pitch or abs(t.base_rpy[w, 1]) > t.max_roll_pitch
        low = t.base_pos[w, 2] - min(t.foot_pos[w, 0, 2], t.foot_pos[w, 1, 2]) < t.min_height
        t.terminated[w] = tilted or low or t.diverged[w]
        clip_over = t.pose_mode and t.clip_time[w] >= t.clip_duration[t.clip[w]] - t.clock_tolerance
        t.truncated[w] = (t.steps[w] >= t.max_steps or clip_over) and not t.terminated[w]
