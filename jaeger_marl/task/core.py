"""``WbcTask``: the whole-body-control task over a :class:`BatchSim`, batched over worlds.

The single source of truth for commands, references, observations, rewards and terminations;
the PettingZoo, TorchRL and Gymnasium front-ends are thin views over it.

Per-step observation (the paper's appendix table), in this order::

    base angular velocity * ang_vel_scale      3
    projected gravity                          3
    tracking command                           5   root: vx, vy, yaw rate (scaled), sin, cos of the gait clock
                                                   pose: vx, vy, yaw rate (scaled), target roll, target pitch
    (q - q_default) * dof_pos_scale            ndof
    qdot * dof_vel_scale                       ndof
    previous actions (both agents)             ndof
    reference joint angles (rad)               ndof   root mode: lower-body entries are 0

H1: 87 values, H1-2: 95. The lower agent sees the last ``lower_history`` steps, the upper agent the
last ``upper_history`` (oldest first, flattened), both cut from one ring buffer written twice so
every window is a zero-copy view.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Optional, Sequence

import numpy as np

from .. import snapshot
from ..math import projected_gravity, quat_to_rpy
from ..robots import Robot, get_robot
from ..sim import BatchSim
from .config import TaskConfig, check_amplitude_scale
from .kinematics import SoleKinematics
from .motion_library import MotionLibrary
from .procedural import procedural_library
from .rewards import active_terms


CLOCK_TOLERANCE = 1e-9  # s; far above the rounding of summed policy steps, far below a step


@lru_cache(maxsize=8)
def _default_library(robot_name: str, num_clips: int) -> MotionLibrary:
    return procedural_library(get_robot(robot_name), num_clips)


class WbcTask:
    """JAEGER's task for N worlds: ``reset(worlds)``, ``step(actions)``, observation views."""

    def __init__(self, robot: str | Robot = "h1", num_worlds: int = 1,
                 config: Optional[TaskConfig] = None, seed: Optional[int] = None,
                 library: Optional[MotionLibrary] = None):
        self.robot = get_robot(robot) if isinstance(robot, str) else robot
        self.config = cfg = config or TaskConfig()
        self.num_worlds = n = int(num_worlds)
        self.rng = np.random.default_rng(seed)
        self.sim = BatchSim(self.robot, n, nthread=cfg.nthread, randomization=cfg.randomization,
                            terrain=cfg.terrain, seed=int(self.rng.integers(2**31)))
        self.library = library or self._load_library()
        self.library.check_robot(self.robot.name, self.robot.joint_names)
        self._soles = SoleKinematics(self.robot)
        self.ref_sole_height = self._soles.heights(self.library.root_pos, self.library.root_quat,
                                                   self.library.dof_pos)
        self.terms = active_terms(cfg.mode, cfg.reward_weights)
        self.dt = self.sim.policy_dt
        self.max_steps = int(round(cfg.episode_length_s / self.dt))
        self.weight = float(self.sim.model.body_subtreemass[1] * 9.81)
        lo, hi = self.robot.joint_range[:, 0], self.robot.joint_range[:, 1]
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * cfg.soft_limit
        self.soft_range = np.stack([mid - half, mid + half], axis=1)
        self.action_low, self.action_high = self._action_bounds()

        d = self.robot.num_dof
        self.obs_dim = 11 + 4 * d
        self.reference_slice = slice(11 + 3 * d, 11 + 4 * d)  # reference joints in a per-step observation
        self.history = max(cfg.lower_history, cfg.upper_history)
        self._ring = np.zeros((n, 2 * self.history, self.obs_dim), dtype=np.float32)
        self._slot = 0
        self.step_obs = np.zeros((n, self.obs_dim), dtype=np.float32)
        self.privileged_dim = 3 + 1 + (self.sim.model.nbody - 1) + 3 + 2 * d + 6 + 1
        self.state_dim = self.obs_dim + self.privileged_dim
        self.state = np.zeros((n, self.state_dim), dtype=np.float32)

        self.actions = np.zeros((n, d))
        self.prev_actions = np.zeros((n, d))
        self.prev_prev_actions = np.zeros((n, d))
        self.command = np.zeros((n, 3))
        self.ref_dof = np.zeros((n, d))
        self.ref_roll_pitch = np.zeros((n, 2))
        self.ref_feet_height = np.zeros((n, 2))
        self.clip = np.zeros(n, dtype=np.int64)
        self.clip_time = np.zeros(n)
        self.gait_phase = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.air_time = np.zeros((n, 2))
        self.air_time_at_touchdown = np.zeros((n, 2))
        self.first_contact = np.zeros((n, 2), dtype=bool)
        self._last_contact = np.zeros((n, 2), dtype=bool)
        self.reward = np.zeros(n)
        self.episode_return = np.zeros(n)  # undiscounted sum of the shared reward so far
        self.reward_terms = {t.name: np.zeros(n) for t in self.terms}
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.reset()

    # ------------------------------------------------------------------------ setup helpers
    def _load_library(self) -> MotionLibrary:
        cfg = self.config
        if cfg.motion_library is not None:
            library = MotionLibrary.load(cfg.motion_library)
        elif self.robot.name in ("h1", "h1_2"):
            library = _default_library(self.robot.name, cfg.procedural_clips)
        else:
            library = procedural_library(self.robot, cfg.procedural_clips)
        if cfg.clips == "all":
            return library
        train, held_out = library.split(cfg.holdout_fraction)
        return train if cfg.clips == "train" else held_out

    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """[-1, 1] intersected with the joint range expressed in action units."""
        scale, q0 = self.robot.action_scale, self.robot.default_pose
        rng = self.robot.joint_range
        low = np.maximum(-1.0, (rng[:, 0] - q0) / scale)
        high = np.minimum(1.0, (rng[:, 1] - q0) / scale)
        return low.astype(np.float32), high.astype(np.float32)

    def set_curriculum(self, *, amplitude_scale: float, hold_upper_default: bool) -> None:
        """Change the curriculum knobs mid-run; running episodes follow from their next step."""
        check_amplitude_scale(amplitude_scale)
        self.config.amplitude_scale = float(amplitude_scale)
        self.config.hold_upper_default = bool(hold_upper_default)

    def seed(self, seed: Optional[int]) -> None:
        """Reseed every random draw (commands, clips, randomisation, pushes) from one seed."""
        self.rng = np.random.default_rng(seed)
        self.sim.rng = np.random.default_rng(self.rng.integers(2**63))

    def state_dict(self) -> dict:
        """Everything needed to continue exactly from here (the motion library is configuration)."""
        return {"task": snapshot.take(self, scalars=("_slot",)), "sim": self.sim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        snapshot.restore(self, state["task"], scalars=("_slot",))
        self.sim.load_state_dict(state["sim"])

    # ------------------------------------------------------------------------- observation views
    def window(self, steps: int) -> np.ndarray:
        """[N, steps * obs_dim] view of the last ``steps`` per-step observations, oldest first."""
        end = self._slot + self.history + 1
        return self._ring[:, end - steps:end].reshape(self.num_worlds, steps * self.obs_dim)

    @property
    def lower_obs(self) -> np.ndarray:
        return self.window(self.config.lower_history)

    @property
    def upper_obs(self) -> np.ndarray:
        return self.window(self.config.upper_history)

    # ---------------------------------------------------------------------------------- reset
    def reset(self, worlds: Optional[Sequence[int] | np.ndarray] = None) -> np.ndarray:
        """Start new episodes in ``worlds`` (all by default); returns their indices."""
        ids = np.arange(self.num_worlds) if worlds is None else np.asarray(worlds, np.int64).reshape(-1)
        if ids.size == 0:
            return ids
        lib, k = self.library, ids.size
        self.clip[ids] = self.rng.integers(len(lib), size=k)
        if self.config.mode == "pose":
            # Start somewhere in the clip, leaving at least a second of motion to track.
            room = np.maximum(lib.duration[self.clip[ids]] - 1.0, 0.0)
            self.clip_time[ids] = self.rng.uniform(0.0, 1.0, k) * room
            i0, _, _ = lib.frame_index(self.clip[ids], self.clip_time[ids])
            dof = self._scaled(lib.dof_pos[i0])
            if self.config.hold_upper_default:
                dof[:, self.robot.upper_idx] = self.robot.default_pose[self.robot.upper_idx]
            qpos = np.zeros((k, self.sim.model.nq))
            qpos[:, 2] = lib.root_pos[i0, 2]
            qpos[:, 3:7] = lib.root_quat[i0]
            qpos[:, 7:] = dof
            if self.config.amplitude_scale != 1.0 or self.config.hold_upper_default:
                # Not the clip's own pose any more: put its lower sole on the ground instead.
                qpos[:, 2] -= self._soles.heights(qpos[:, :3], qpos[:, 3:7], dof).min(axis=1)
            self.sim.reset(ids, qpos=qpos)
        else:
            self.clip_time[ids] = 0.0
            self.sim.reset(ids)
            self._sample_commands(ids)
        self.gait_phase[ids] = 0.0
        self.steps[ids] = 0
        self.actions[ids] = self.prev_actions[ids] = self.prev_prev_actions[ids] = 0.0
        self.air_time[ids] = 0.0
        self._last_contact[ids] = True
        self.terminated[ids] = self.truncated[ids] = False
        self.episode_return[ids] = self.reward[ids] = 0.0
        for values in self.reward_terms.values():
            values[ids] = 0.0  # no stale per-term values in the first infos of an episode
        self._update_references(ids)
        self._write_observation(ids)
        # A new episode's history is its first observation repeated (no leak from the last one).
        self._ring[ids] = self.step_obs[ids, None, :]
        return ids

    def _sample_commands(self, ids: np.ndarray) -> None:
        cfg, k = self.config, ids.size
        cmd = np.stack([self.rng.uniform(*cfg.lin_vel_x, k), self.rng.uniform(*cfg.lin_vel_y, k),
                        self.rng.uniform(*cfg.yaw_rate, k)], axis=1)
        cmd[self.rng.uniform(size=k) < cfg.standing_probability] = 0.0
        self.command[ids] = cmd

    def _scaled(self, dof: np.ndarray) -> np.ndarray:
        """Reference amplitude curriculum: default + scale * (clip - default)."""
        q0 = self.robot.default_pose
        return q0 + self.config.amplitude_scale * (dof - q0)

    def _update_references(self, ids: np.ndarray) -> None:
        """Reference joints, roll/pitch, feet heights (and pose-mode commands) at the clip time."""
        lib, cfg = self.library, self.config
        clip, time = self.clip[ids], self.clip_time[ids]
        ref = self._scaled(lib.sample(lib.dof_pos, clip, time))
        up, lo = self.robot.upper_idx, self.robot.lower_idx
        if cfg.hold_upper_default:
            ref[:, up] = self.robot.default_pose[up]
        if cfg.mode == "pose":
            self.command[ids, :2] = lib.sample(lib.lin_vel_heading, clip, time)
            self.command[ids, 2] = lib.sample(lib.yaw_rate, clip, time)
            self.ref_roll_pitch[ids, 0] = lib.sample(lib.roll, clip, time)
            self.ref_roll_pitch[ids, 1] = lib.sample(lib.pitch, clip, time)
            self.ref_feet_height[ids] = lib.sample(self.ref_sole_height, clip, time)
        else:
            ref[:, lo] = 0.0
            self.ref_roll_pitch[ids] = 0.0
            self.ref_feet_height[ids] = self._gait_feet_height(ids)
        self.ref_dof[ids] = ref

    def _gait_feet_height(self, ids: np.ndarray) -> np.ndarray:
        cfg = self.config
        phase = (self.gait_phase[ids, None] + np.array([0.0, 0.5])) % 1.0
        swing = (phase - cfg.stance_fraction) / (1.0 - cfg.stance_fraction)
        height = np.where(swing > 0, cfg.swing_height * np.sin(np.pi * np.clip(swing, 0, 1)), 0.0)
        standing = np.abs(self.command[ids]).max(axis=1) < 0.1
        height[standing] = 0.0
        return height

    # ----------------------------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> None:
        """Apply ``actions`` [N, ndof] (clipped to the action bounds), advance one policy step.

        Afterwards ``reward``, ``reward_terms``, ``terminated``, ``truncated`` and the observation
        views describe the new state; finished worlds are not reset here (the caller decides).
        """
        n, d = self.num_worlds, self.robot.num_dof
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (n, d):
            raise ValueError(f"actions: expected shape {(n, d)}, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("actions: contains NaN or inf")
        self.prev_prev_actions[:] = self.prev_actions
        self.prev_actions[:] = self.actions
        np.clip(actions, self.action_low, self.action_high, out=self.actions)
        if self.config.hold_upper_default:
            self.actions[:, self.robot.upper_idx] = 0.0
        self.sim.step(self.robot.default_pose + self.robot.action_scale * self.actions)

        self.steps += 1
        self.clip_time += self.dt
        self.gait_phase = (self.gait_phase + self.dt / self.config.gait_period) % 1.0
        everyone = slice(None)  # a slice, not an index array: no gather copies on the hot path
        self._advance_commands()
        self._update_references(everyone)
        self._update_feet()
        self._write_observation(everyone)
        self._push_history()
        self._compute_done()
        self._compute_reward()

    def _advance_commands(self) -> None:
        lib, cfg = self.library, self.config
        if cfg.mode == "root":
            every = int(round(cfg.command_resample_s / self.dt))
            due = np.flatnonzero(self.steps % every == 0)
            if due.size:
                self._sample_commands(due)
            ended = np.flatnonzero(self.clip_time > lib.duration[self.clip])
            if ended.size:  # upper-body references continue with a new clip
                self.clip[ended] = self.rng.integers(len(lib), size=ended.size)
                self.clip_time[ended] = 0.0

    def _update_feet(self) -> None:
        contact = self.sim.foot_contact
        filtered = contact | self._last_contact
        self.first_contact[:] = (self.air_time > 0.0) & filtered
        self.air_time += self.dt
        self.air_time_at_touchdown[:] = self.air_time
        self.air_time *= ~filtered
        self._last_contact[:] = contact

    def _write_observation(self, ids: np.ndarray) -> None:
        """The per-step observation and the critic state for ``ids``."""
        sim, cfg, r = self.sim, self.config, self.robot
        d = r.num_dof
        self.projected_gravity = projected_gravity(sim.base_quat)
        self.base_rpy = quat_to_rpy(sim.base_quat)
        yaw = self.base_rpy[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        v = sim.base_lin_vel_world
        self.base_lin_vel_heading = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)
        self.feet_height = sim.foot_pos[:, :, 2]

        o = self.step_obs
        o[ids, 0:3] = sim.base_ang_vel[ids] * cfg.ang_vel_scale
        o[ids, 3:6] = self.projected_gravity[ids]
        o[ids, 6:8] = self.command[ids, :2] * cfg.lin_vel_scale
        o[ids, 8] = self.command[ids, 2] * cfg.ang_vel_scale
        if cfg.mode == "root":
            o[ids, 9] = np.sin(2 * np.pi * self.gait_phase[ids])
            o[ids, 10] = np.cos(2 * np.pi * self.gait_phase[ids])
        else:
            o[ids, 9:11] = self.ref_roll_pitch[ids]
        o[ids, 11:11 + d] = (sim.joint_pos[ids] - r.default_pose) * cfg.dof_pos_scale
        o[ids, 11 + d:11 + 2 * d] = sim.joint_vel[ids] * cfg.dof_vel_scale
        o[ids, 11 + 2 * d:11 + 3 * d] = self.actions[ids]
        o[ids, self.reference_slice] = self.ref_dof[ids]

        st = self.state
        st[ids, :self.obs_dim] = o[ids]
        k = self.obs_dim
        nb = sim.model.nbody - 1
        for width, value in ((3, sim.base_lin_vel[ids] * cfg.lin_vel_scale),
                             (1, sim.friction[ids, None]),
                             (nb, sim.mass_scale[ids]),
                             (3, sim.base_com_offset[ids]),
                             (d, sim.kp_scale[ids]),
                             (d, sim.kd_scale[ids]),
                             (6, sim.foot_force[ids].reshape(-1, 6) / self.weight),
                             (1, sim.delay_substeps[ids, None] * sim.dt)):
            st[ids, k:k + width] = value
            k += width

    def _push_history(self) -> None:
        h = self.history
        self._slot = (self._slot + 1) % h
        self._ring[:, self._slot] = self.step_obs
        self._ring[:, self._slot + h] = self.step_obs

    def _compute_reward(self) -> None:
        self.reward[:] = 0.0
        for term in self.terms:
            value = self.reward_terms[term.name]
            value[:] = term.fn(self)
            value *= term.weight * self.dt
            value[self.sim.diverged] = 0.0  # those worlds were reset mid-step: nothing to score
            self.reward += value
        self.episode_return += self.reward

    def _compute_done(self) -> None:
        cfg, sim = self.config, self.sim
        tilted = (np.abs(self.base_rpy[:, :2]) > cfg.max_roll_pitch).any(axis=1)
        low = (sim.base_pos[:, 2] - sim.foot_pos[:, :, 2].min(axis=1)
               < cfg.min_base_height * self.robot.base_height)
        np.logical_or(tilted | low, sim.diverged, out=self.terminated)
        self.truncated[:] = (self.steps >= self.max_steps) & ~self.terminated
        if cfg.mode == "pose":
            # The clip time is a running sum of dt, so allow for its rounding (0.2 s would
            # otherwise end after 11 steps of 0.02 s, not 10).
            clip_over = self.clip_time >= self.library.duration[self.clip] - CLOCK_TOLERANCE
            self.truncated |= clip_over & ~self.terminated

    def close(self) -> None:
        self.sim.close()
