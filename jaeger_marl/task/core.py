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

The per-step work after the physics runs in the compiled kernels of :mod:`.kernels` and
:mod:`.rewards`, over arrays bound to them once at construction.
"""

from __future__ import annotations

import functools
import numbers
from typing import Optional, Sequence

import numpy as np

from .. import snapshot
from ..held import compiled_for, hold, kernel_input
from ..robots import Robot, get_robot
from ..sim import BatchSim
from . import kernels
from .config import TaskConfig, check_amplitude_scale
from .kinematics import SoleKinematics
from .motion_library import MotionLibrary
from .procedural import procedural_library
from .rewards import REWARD_NAMES, active_terms


CLOCK_TOLERANCE = 1e-9  # s; far above the rounding of summed policy steps, far below a step
# What _bind_views makes, not pickled: views (their copies would be detached) and kernel bindings.
_BOUND = ("_arrays", "_prepare_step", "_after_step", "reward_terms", "_flat_ring")


@functools.lru_cache(maxsize=8)
def _default_library(robot_name: str, num_clips: int) -> MotionLibrary:
    return procedural_library(get_robot(robot_name), num_clips)


def checked_seed(seed) -> Optional[int]:
    """``seed`` as a Python int (numpy integers included), or None; anything else is refused by
    name, before a front-end's reset has changed anything."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    return int(seed)


class WbcTask:
    """JAEGER's task for N worlds: ``reset(worlds)``, ``step(actions)``, observation views."""

    def __init__(self, robot: str | Robot = "h1", num_worlds: int = 1,
                 config: Optional[TaskConfig] = None, seed: Optional[int] = None,
                 library: Optional[MotionLibrary] = None):
        self.robot = get_robot(robot) if isinstance(robot, str) else robot
        self.config = cfg = config or TaskConfig()
        self.num_worlds = n = int(num_worlds)
        if round(cfg.episode_length_s / self.robot.policy_dt) < 1:  # every step would truncate
            raise ValueError(f"episode_length_s: an episode of {cfg.episode_length_s:g} s rounds to no "
                             f"policy step of {self.robot.policy_dt:g} s")
        self.sim = BatchSim(self.robot, n, nthread=cfg.nthread, randomization=cfg.randomization,
                            terrain=cfg.terrain, terrain_seed=cfg.terrain_seed)
        self.seed(seed)  # as a front-end's reset(seed=...) or set_seed(...) would: the same streams
        if library is not None:
            library.check_robot(self.robot)
        self.library = library or self._load_library()
        self._soles = SoleKinematics(self.robot)
        self.ref_sole_height = self._soles.heights(self.library.root_pos, self.library.root_quat,
                                                   self.library.dof_pos)
        self.terms = active_terms(cfg.mode, cfg.reward_weights)
        self.dt = self.sim.policy_dt
        self.max_steps = int(round(cfg.episode_length_s / self.dt))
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
        # One row per term of the table; the active ones are exposed by name (row views).
        self._term_values = np.zeros((len(REWARD_NAMES), n))
        self._term_scale = np.zeros(len(REWARD_NAMES))
        for term in self.terms:
            self._term_scale[REWARD_NAMES.index(term.name)] = term.weight * self.dt
        self._active_rows = np.array([REWARD_NAMES.index(t.name) for t in self.terms], dtype=np.int64)
        # What every front-end reports as infos, per world, kept by the kernels: the active terms'
        # weighted values in reward_terms order, then diverged (1.0 / 0.0), then the episode step.
        self.info_values = np.zeros((n, len(self.terms) + 2))
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.base_rpy = np.zeros((n, 3))
        self.projected_gravity = np.zeros((n, 3))
        self.base_lin_vel_heading = np.zeros((n, 2))
        self._targets = np.zeros((n, d))
        self._resample_every = max(1, int(round(cfg.command_resample_s / self.dt)))
        self._due = np.zeros(n, dtype=bool)
        self._ended = np.zeros(n, dtype=bool)
        self._bind_views()
        self.reset()

    def _bind_views(self) -> None:
        """``reward_terms`` (rows of the term values) and the kernels' arrays: views and buffers
        that are only ever updated in place. Rebuilt after unpickling, whose copies are detached."""
        sim, cfg, r, lib = self.sim, self.config, self.robot, self.library
        self._flat_ring = self._ring.reshape(self.num_worlds, -1)  # a world's window: one slice
        self.reward_terms = {t.name: self._term_values[row] for t, row in zip(self.terms, self._active_rows)}
        simulator = {name: getattr(sim, name) for name in (
            "base_pos", "base_quat", "base_lin_vel_world", "base_lin_vel", "base_ang_vel", "joint_pos",
            "joint_vel", "joint_acc", "torque", "foot_pos", "foot_force", "foot_contact", "foot_ground", "diverged",
            "friction", "mass_scale", "base_com_offset", "kp_scale", "kd_scale", "delay_substeps",
            "weight")}
        task = {name: getattr(self, name) for name in (
            "clip", "clip_time", "gait_phase", "steps", "command", "ref_dof", "ref_roll_pitch",
            "ref_feet_height", "actions", "prev_actions", "prev_prev_actions", "air_time",
            "air_time_at_touchdown", "first_contact", "base_rpy", "projected_gravity",
            "base_lin_vel_heading", "step_obs", "state", "terminated", "truncated", "reward",
            "episode_return", "soft_range", "action_low", "action_high")}
        task.update(info_values=self.info_values, active_rows=self._active_rows)
        self._arrays = hold(kernels.TaskArrays(
            **simulator, **task,
            default_pose=r.default_pose, upper_idx=r.upper_idx, lower_idx=r.lower_idx,
            torque_soft_limit=cfg.soft_limit * r.torque_limit,
            velocity_soft_limit=cfg.soft_limit * r.velocity_limit,
            clip_start=lib.start, clip_length=lib.length, clip_fps=lib.fps, clip_duration=lib.duration,
            frame_dof_pos=lib.dof_pos, frame_lin_vel_heading=lib.lin_vel_heading,
            frame_yaw_rate=lib.yaw_rate, frame_roll_pitch=np.stack([lib.roll, lib.pitch], axis=1),
            frame_sole_height=self.ref_sole_height,
            everyone=np.arange(self.num_worlds), last_contact=self._last_contact, due=self._due,
            ended=self._ended, targets=self._targets,
            history=self._ring, term_values=self._term_values, term_scale=self._term_scale,
            pose_mode=cfg.mode == "pose",
            obs_scales=np.array([cfg.ang_vel_scale, cfg.lin_vel_scale, cfg.dof_pos_scale, cfg.dof_vel_scale]),
            physics_dt=sim.dt, policy_dt=self.dt, action_scale=r.action_scale,
            gait_period=cfg.gait_period, resample_every=self._resample_every,
            stance_fraction=cfg.stance_fraction, swing_height=cfg.swing_height,
            max_roll_pitch=cfg.max_roll_pitch, min_height=cfg.min_base_height * r.base_height,
            max_steps=self.max_steps, clock_tolerance=CLOCK_TOLERANCE,
            air_time_target=cfg.air_time_target, max_contact_force=cfg.max_contact_force))
        self._prepare_step = compiled_for(kernels.prepare_step, self._arrays, self.actions,
                                          cfg.hold_upper_default)
        self._after_step = compiled_for(kernels.after_step, self._arrays, cfg.amplitude_scale,
                                        cfg.hold_upper_default, self._slot)

    # ------------------------------------------------------------------------ setup helpers
    def _load_library(self) -> MotionLibrary:
        cfg = self.config
        if cfg.motion_library is not None:
            library = MotionLibrary.load(cfg.motion_library)
            try:
                library.check_robot(self.robot)
            except ValueError as exc:
                raise ValueError(f"{cfg.motion_library}: {exc}") from None
        elif self.robot.name in ("h1", "h1_2"):
            library = _default_library(self.robot.name, cfg.procedural_clips)
        else:
            library = procedural_library(self.robot, cfg.procedural_clips)
        if cfg.clips == "all":
            return library
        train, held_out = library.split(cfg.holdout_fraction)
        return train if cfg.clips == "train" else held_out

    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The joint range expressed in action units, intersected with [-1, 1] unless
        ``action_bounds`` is ``"joint_range"``."""
        scale, q0 = self.robot.action_scale, self.robot.default_pose
        rng = self.robot.joint_range
        low, high = (rng[:, 0] - q0) / scale, (rng[:, 1] - q0) / scale
        if self.config.action_bounds == "unit":
            low, high = np.maximum(-1.0, low), np.minimum(1.0, high)
        return low.astype(np.float32), high.astype(np.float32)

    def set_curriculum(self, *, amplitude_scale: float, hold_upper_default: bool) -> None:
        """Change the curriculum knobs mid-run; running episodes follow from their next step."""
        check_amplitude_scale(amplitude_scale)
        self.config.amplitude_scale = amplitude_scale  # TaskConfig checks and casts both
        self.config.hold_upper_default = hold_upper_default

    def seed(self, seed: Optional[int]) -> None:
        """Reseed every random draw (commands, clips, randomisation, pushes) from one seed."""
        self.rng = np.random.default_rng(checked_seed(seed))
        self.sim.rng = np.random.default_rng(self.rng.integers(2**63))

    def state_dict(self) -> dict:
        """Everything needed to continue exactly from here (the motion library is configuration)."""
        return {"task": snapshot.take(self, scalars=("_slot",)), "sim": self.sim.state_dict()}

    def _snapshot_fields(self) -> dict:
        """Its scalar (the ring's newest slot) and the field a restore rebuilds (the infos' row)."""
        return dict(scalars={"_slot": self.history}, derived=("info_values",))

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict`. Both parts are checked before either is loaded: a
        refused snapshot leaves the task as it was."""
        if not isinstance(state, dict) or state.keys() != {"task", "sim"}:
            got = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"a WbcTask snapshot holds 'task' and 'sim', got {got}")
        snapshot.check(self, state["task"], **self._snapshot_fields())
        self.sim.check_state_dict(state["sim"])
        snapshot.restore(self, state["task"], **self._snapshot_fields())
        self.sim.load_state_dict(state["sim"])
        kernels.record_info(self._arrays, np.arange(self.num_worlds))

    # ------------------------------------------------------------------------- observation views
    def _recent(self, steps: int) -> slice:
        """Ring slots of the last ``steps`` per-step observations, oldest first."""
        end = self._slot + self.history + 1
        return slice(end - steps, end)

    def window(self, steps: int) -> np.ndarray:
        """[N, steps * obs_dim] view of the last ``steps`` per-step observations, oldest first."""
        return self._ring[:, self._recent(steps)].reshape(self.num_worlds, steps * self.obs_dim)

    def world_window(self, steps: int, world: int) -> np.ndarray:
        """A copy of one world's last ``steps`` per-step observations, flattened, oldest first."""
        slots, d = self._recent(steps), self.obs_dim
        return self._flat_ring[world, slots.start * d:slots.stop * d].copy()

    @property
    def lower_obs(self) -> np.ndarray:
        return self.window(self.config.lower_history)

    @property
    def upper_obs(self) -> np.ndarray:
        return self.window(self.config.upper_history)

    def world_info(self, world: int) -> list[float]:
        """One world's ``info_values`` after the last step or reset: each reward term's weighted
        value in ``reward_terms`` order, then 1.0 if the world diverged (else 0.0), then its
        episode step."""
        return self.info_values[world].tolist()

    # ---------------------------------------------------------------------------------- reset
    def reset(self, worlds: Optional[Sequence[int] | np.ndarray] = None) -> np.ndarray:
        """Start new episodes in ``worlds`` (all by default); returns their indices."""
        # checked before any state changes: a rejected reset changes nothing
        self.sim.check_open("reset()")
        ids = np.arange(self.num_worlds) if worlds is None else self.sim.world_ids(worlds)
        if ids.size == 0:
            return ids
        lib, k = self.library, ids.size
        self.clip[ids] = self.rng.integers(len(lib), size=k)
        if self.config.mode == "pose":
            # Start on a frame of the clip, leaving at least a second of motion to track: the
            # start pose is then the first reference itself, not a frame beside it.
            clips = self.clip[ids]
            room = np.maximum(lib.duration[clips] - 1.0, 0.0)
            frame = np.floor(self.rng.uniform(0.0, 1.0, k) * room * lib.fps[clips]).astype(np.int64)
            self.clip_time[ids] = frame / lib.fps[clips]
            i0 = lib.start[clips] + frame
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
        self.sim.diverged[ids] = False  # a new episode has not diverged (yet)
        kernels.after_reset(self._arrays, ids, self.config.amplitude_scale,
                            self.config.hold_upper_default)
        return ids

    def _sample_commands(self, ids: np.ndarray) -> None:
        """Each world's (vx, vy, yaw rate) uniform in its ranges, or zero ("stand still") with
        ``standing_probability``. One generator call gives the numbers that four ``uniform``
        calls (vx, vy, yaw rate, standing) gave: after a physics step each numpy call costs µs."""
        cfg = self.config
        low, high = np.array([cfg.lin_vel_x, cfg.lin_vel_y, cfg.yaw_rate]).T[:, :, None]
        u = self.rng.random((4, ids.size))
        cmd = low + (high - low) * u[:3]
        cmd[:, u[3] < cfg.standing_probability] = 0.0
        self.command[ids] = cmd.T

    def _scaled(self, dof: np.ndarray) -> np.ndarray:
        """Reference amplitude curriculum: default + scale * (clip - default)."""
        q0 = self.robot.default_pose
        return q0 + self.config.amplitude_scale * (dof - q0)

    # ----------------------------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> None:
        """Apply ``actions`` [N, ndof] (clipped to the action bounds), advance one policy step.

        Afterwards ``reward``, ``reward_terms``, ``terminated``, ``truncated`` and the observation
        views describe the new state; finished worlds are not reset here (the caller decides).
        """
        cfg = self.config
        self.sim.check_open()  # before the step's first change: a rejected step changes nothing
        actions = kernel_input(actions, self.actions.shape, "actions")
        status = self._prepare_step(self._arrays, actions, cfg.hold_upper_default)
        if status == kernels.NOT_FINITE:
            raise ValueError("actions: contains NaN or inf")
        if status == kernels.COMMANDS_DUE:
            self._advance_commands()
        self.sim.step(self._targets)
        self._slot = (self._slot + 1) % self.history
        self._after_step(self._arrays, cfg.amplitude_scale, cfg.hold_upper_default, self._slot)

    def _advance_commands(self) -> None:
        """New commands for the worlds due one; a new upper-body clip where the clip has ended."""
        due, ended = np.flatnonzero(self._due), np.flatnonzero(self._ended)
        if due.size:
            self._sample_commands(due)
        if ended.size:
            self.clip[ended] = self.rng.integers(len(self.library), size=ended.size)
            self.clip_time[ended] = 0.0

    def close(self) -> None:
        self.sim.close()

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in _BOUND}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)  # the simulator has rebuilt its own views by now
        self._bind_views()
