"""``BatchSim``'s work around the ``mujoco.rollout`` call, compiled with numba.

Why compiled: in numpy, one step's bookkeeping (control delay, state copy, joint accelerations,
sensors, divergence checks) was some forty calls on arrays of a few dozen elements. At one world
that cost about 70 µs, as much as the physics of the step. Here it is two calls, each one pass
over the worlds. The arrays travel in one :class:`SimArrays`, held by reference
(:func:`jaeger_marl.held.hold`); the simulator updates them in place and never rebinds them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .imu import velocimeter


class SimArrays(NamedTuple):
    """Everything the kernels read or write; ``[N, ...]`` arrays are per world."""

    state: np.ndarray  # [N, nstate] mjSTATE_FULLPHYSICS: time, qpos, qvel, ...
    traj_state: np.ndarray  # [N, nsub, nstate] rollout's output
    traj_sens: np.ndarray  # [N, nsub, nsensordata]
    control: np.ndarray  # [N, nsub, nu] rollout's input
    target_history: np.ndarray  # [depth * N, nu] ring of issued targets, row = slot * N + world
    lag: np.ndarray  # [N, nsub] policy steps back each substep's target was issued
    delay_substeps: np.ndarray  # [N] each world's control delay, in physics substeps
    targets: np.ndarray  # [N, nu] the latest issued
    expected_time: np.ndarray  # [N] each world's clock after this step
    episode_steps: np.ndarray  # [N]
    joint_acc: np.ndarray  # [N, dof]
    prev_joint_vel: np.ndarray  # [N, dof]
    base_lin_vel: np.ndarray  # [N, 3] velocimeter, base frame
    foot_pos: np.ndarray  # [N, 2, 3]
    foot_vel: np.ndarray  # [N, 2, 3]
    foot_force: np.ndarray  # [N, 2, 3] force on the foot, world frame
    foot_contact: np.ndarray  # [N, 2]
    foot_ground: np.ndarray  # [N, 2] the terrain's height under each sole
    diverged: np.ndarray  # [N]
    imu_pos: np.ndarray  # [3] the IMU site in the base frame
    foot_pos_adr: np.ndarray  # [2] sensordata address of each sole's position (3 values)
    foot_vel_adr: np.ndarray  # [2]
    foot_force_adr: np.ndarray  # [2] the force the foot exerts (negated into foot_force)
    ground_heights: np.ndarray  # [nrow, ncol] the terrain's vertices (scene.ground_grid)
    ground_centre: np.ndarray  # [3]
    ground_half: np.ndarray  # [2] half extents in x, y
    nq: int
    nv: int
    push_every: int  # policy steps between pushes, 0 for none
    policy_dt: float
    physics_dt: float
    max_speed: float  # m/s or rad/s beyond which a world has diverged
    contact_threshold: float  # N of vertical force for a foot contact


NOT_FINITE, NO_PUSH, PUSH_DUE = -1, 0, 1  # what before_rollout reports


@njit(cache=True, inline="always")
def ground_height(heights, centre, half, x, y):
    """The terrain's z under (x, y): MuJoCo's heightfield surface, two triangles per grid cell
    split along its (row, col)-(row + 1, col + 1) diagonal (exact against mj_ray); past the edge,
    the edge's height; NaN for a non-finite point (a diverged world)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return math.nan
    nrow, ncol = heights.shape
    fx = min(max((x - centre[0] + half[0]) / (2.0 * half[0]) * (ncol - 1), 0.0), ncol - 1.0)
    fy = min(max((y - centre[1] + half[1]) / (2.0 * half[1]) * (nrow - 1), 0.0), nrow - 1.0)
    c, r = min(int(fx), ncol - 2), min(int(fy), nrow - 2)
    ax, ay = fx - c, fy - r
    h00, h11 = heights[r, c], heights[r + 1, c + 1]
    if ax >= ay:
        z = h00 + ax * (heights[r, c + 1] - h00) + ay * (h11 - heights[r, c + 1])
    else:
        z = h00 + ay * (heights[r + 1, c] - h00) + ax * (h11 - heights[r + 1, c])
    return centre[2] + z


@njit(cache=True, inline="always")
def all_finite(values):
    """Whether every element of the 2-D array ``values`` is finite (checked before any write,
    so that a rejected call changes nothing)."""
    for row in values:
        for x in row:
            if not math.isfinite(x):
                return False
    return True


@njit(cache=True)
def before_rollout(holder, requested, head):
    """Issue ``requested`` [N, nu] as the targets in ring slot ``head`` and build the rollout's
    control: substep j of world w applies the target issued ``lag[w, j]`` policy steps ago.

    Returns NOT_FINITE, changing nothing, if any requested value is not finite; otherwise
    PUSH_DUE if some world is due a push this step, else NO_PUSH.
    """
    s = holder.arrays
    if not all_finite(requested):
        return NOT_FINITE
    n = requested.shape[0]
    depth = s.target_history.shape[0] // n
    push = False
    for w in range(n):
        s.target_history[head * n + w] = requested[w]
        s.targets[w] = requested[w]
        for sub in range(s.lag.shape[1]):
            s.control[w, sub] = s.target_history[((head - s.lag[w, sub]) % depth) * n + w]
        s.expected_time[w] = s.state[w, 0] + s.policy_dt
        push |= s.push_every > 0 and s.episode_steps[w] > 0 and s.episode_steps[w] % s.push_every == 0
    return PUSH_DUE if push else NO_PUSH


@njit(cache=True)
def after_rollout(holder):
    """Take the rollout's final state, derive joint accelerations and sensors, flag divergence
    (non-finite state or sensors, runaway speed, or MuJoCo's bad-qacc auto-reset, which restarts
    the world's clock). Returns whether any world diverged."""
    s = holder.arrays
    v0 = 1 + s.nq
    dof = s.joint_acc.shape[1]
    any_diverged = False
    for w in range(s.state.shape[0]):
        s.state[w] = s.traj_state[w, -1]
        s.episode_steps[w] += 1
        for j in range(dof):
            vel = s.state[w, v0 + 6 + j]
            s.joint_acc[w, j] = (vel - s.prev_joint_vel[w, j]) / s.policy_dt
            s.prev_joint_vel[w, j] = vel
        finite = True  # branch-free, unlike all_finite: this pass took 8.8 µs at N = 64 against 11.3
        for x in s.state[w]:
            finite &= math.isfinite(x)
        for x in s.traj_sens[w, -1]:
            finite &= math.isfinite(x)
        runaway = False
        for x in s.state[w, v0:v0 + s.nv]:
            runaway |= abs(x) > s.max_speed
        clock_restarted = abs(s.state[w, 0] - s.expected_time[w]) > 0.5 * s.physics_dt
        s.diverged[w] = not finite or runaway or clock_restarted
        any_diverged |= s.diverged[w]
    read_sensors(holder)
    return any_diverged


@njit(cache=True)
def after_reset(holder, ids, start_qpos):
    """The bookkeeping of worlds ``ids`` whose start states ``start_qpos`` [k, nq] were just
    written: every slot of their target ring holds the start pose (so no stale target acts
    through the delay), each substep's lag follows the world's delay, counters and accelerations
    start at zero; then the sensors are read."""
    s = holder.arrays
    n, nsub = s.targets.shape[0], s.lag.shape[1]
    depth = s.target_history.shape[0] // n
    v0 = 1 + s.nq
    for j in range(ids.size):
        w = ids[j]
        # Substep j applies the newest target issued at least `delay` substeps before it.
        for sub in range(nsub):
            s.lag[w, sub] = min(max(-((sub - s.delay_substeps[w]) // nsub), 0), depth - 1)
        for slot in range(depth):
            s.target_history[slot * n + w] = start_qpos[j, 7:]
        s.targets[w] = start_qpos[j, 7:]
        s.episode_steps[w] = 0
        s.prev_joint_vel[w] = s.state[w, v0 + 6:v0 + s.nv]
        s.joint_acc[w] = 0.0
    read_sensors(holder)


@njit(cache=True)
def read_sensors(holder):
    """The IMU's velocimeter at the final state; the soles and foot forces from the last substep's
    record; foot contact from the vertical force; the ground under each sole."""
    s = holder.arrays
    qpos = s.state[:, 1:1 + s.nq]
    qvel = s.state[:, 1 + s.nq:1 + s.nq + s.nv]
    velocimeter(qpos[:, 3:7], qvel[:, 0:3], qvel[:, 3:6], s.imu_pos, s.base_lin_vel)
    for w in range(s.state.shape[0]):
        sens = s.traj_sens[w, -1]
        for foot in range(2):
            for i in range(3):
                s.foot_pos[w, foot, i] = sens[s.foot_pos_adr[foot] + i]
                s.foot_vel[w, foot, i] = sens[s.foot_vel_adr[foot] + i]
                s.foot_force[w, foot, i] = -sens[s.foot_force_adr[foot] + i]
            s.foot_contact[w, foot] = s.foot_force[w, foot, 2] > s.contact_threshold
            s.foot_ground[w, foot] = ground_height(s.ground_heights, s.ground_centre, s.ground_half,
                                                   s.foot_pos[w, foot, 0], s.foot_pos[w, foot, 1])
