"""``BatchSim``: N MuJoCo worlds of one robot, stepped at policy rate.

Each :meth:`BatchSim.step` makes one ``mujoco.rollout`` call over all worlds for ``decimation``
substeps on a persistent thread pool, so no Python runs per physics substep. PD control runs inside
MuJoCo (position servos); the control delay is realised by choosing, for each substep, which of the
recently issued targets is in effect. Results are read into preallocated ``[N, ...]`` arrays.

A world whose physics diverges (non-finite state, runaway velocity, or MuJoCo's own bad-qacc
auto-reset) is flagged in :attr:`diverged` and reset; the other worlds carry on.

Timing of the readings: the state (positions, velocities) and the IMU's gyro and velocimeter are
those of the instant the policy step ends. The other sensors (sole positions and velocities,
foot contact forces, joint torques) are MuJoCo's record of the last substep: computed before it
was integrated, one physics substep earlier; the forces and torques are those that acted over it.
"""

from __future__ import annotations

import copy
from typing import Optional, Sequence

import mujoco
import mujoco.rollout
import numpy as np

from .. import snapshot
from ..held import compiled_for, hold, kernel_input
from ..robots.robot import Robot
from . import kernels
from .randomization import DYNAMICS_FIELDS, ModelRandomizer, Randomization
from .scene import build_scene, ground_grid

# A joint or base speed above this (rad/s or m/s) is not a humanoid any more: treat as divergence.
MAX_SPEED = 1.0e3
CONTACT_THRESHOLD = 1.0  # N of vertical force for a foot to count as in contact
# Arrays the simulator owned before its step moved into kernels: derived ones, which checkpoints
# written then still hold, and which are skipped when they are loaded.
RETIRED_STATE = ("_rows", "_imu_pos")
# Not pickled, made again on unpickling: the thread pool, the held kernel arrays and their
# bindings, and the nominal dynamics (derived, but kept: building them on every reset of a world
# with randomisation off cost about 10 µs of its 70, a tight loop, 2026-12-19).
_REBUILT = ("_pool", "_arrays", "_before_rollout", "_after_rollout", "_nominal")


class BatchSim:
    """N worlds of ``robot``; ``step(targets)`` advances all of them by one policy step.

    Arrays exposed (views, updated in place every step): ``base_pos`` [N,3], ``base_quat`` [N,4]
    (w, x, y, z), ``base_lin_vel`` [N,3] and ``base_ang_vel`` [N,3] in the base (IMU) frame,
    at the IMU site,
    ``base_lin_vel_world`` [N,3], ``joint_pos`` / ``joint_vel`` / ``joint_acc`` / ``torque`` [N,dof],
    ``foot_pos`` / ``foot_vel`` / ``foot_force`` [N,2,3] (left, right; force on the foot, world frame),
    ``foot_contact`` [N,2], ``foot_ground`` [N,2] (the terrain's height under each sole, 0 on the
    flat ground), ``diverged`` [N] (worlds reset during the last step), ``targets`` [N,dof].
    """

    def __init__(self, robot: Robot, num_worlds: int = 1, *, nthread: int = 1,
                 randomization: Optional[Randomization] = None, terrain: str = "flat",
                 terrain_seed: int = 0, seed: Optional[int] = None):
        if not isinstance(num_worlds, (int, np.integer)) or num_worlds < 1:
            raise ValueError(f"num_worlds must be a positive integer, got {num_worlds!r}")
        if not isinstance(nthread, (int, np.integer)) or nthread < 1:
            raise ValueError(f"nthread must be a positive integer, got {nthread!r}")
        self.robot = robot
        self.num_worlds = n = int(num_worlds)
        self.nthread = int(nthread)
        self.randomization = randomization or Randomization.off()
        self.terrain = terrain
        self.rng = np.random.default_rng(seed)
        # The terrain is part of the world's definition: its own seed, not one drawn from the rng,
        # so that reseeding the rng (a front-end's reset(seed=...)) gives the same rollouts.
        self.model = build_scene(robot, terrain, seed=terrain_seed)
        self.nsub = robot.decimation
        self.dt = self.model.opt.timestep
        self.policy_dt = self.dt * self.nsub

        m = self.model
        self._check_layout()
        self._randomizer = ModelRandomizer(m, m.body(robot.base_name).id, self.randomization)
        self.models = [copy.copy(m) for _ in range(n)] if self._randomizer.touches_model else [m] * n
        self._pool = self._new_pool()
        self._datas = [mujoco.MjData(m) for _ in range(max(1, self.nthread))]
        self._scratch = mujoco.MjData(m)

        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nstate = mujoco.mj_stateSize(m, spec)
        self._state = np.zeros((n, self.nstate))
        self._traj_state = np.zeros((n, self.nsub, self.nstate))
        self._traj_sens = np.zeros((n, self.nsub, m.nsensordata))
        self._control = np.zeros((n, self.nsub, m.nu))

        # Control delay: a ring of the last `depth` issued targets; per world and substep, which one.
        max_delay = self.randomization.control_delay[1] if self.randomization.control_delay else 0.0
        self._depth = int(np.ceil(max_delay / self.policy_dt)) + 1
        self._history = np.zeros((self._depth * n, m.nu))
        self._head = 0
        self.delay_substeps = np.zeros(n, dtype=np.int64)
        self._lag = np.zeros((n, self.nsub), dtype=np.int64)  # how many policy steps back
        self._expected_time = np.zeros(n)
        self._world = np.arange(n)

        self._push_every = (int(round(self.randomization.push_interval / self.policy_dt))
                            if self.randomization.push_interval else 0)
        if self.randomization.push_interval and self._push_every == 0:
            raise ValueError(f"randomization.push_interval {self.randomization.push_interval} s is "
                             f"shorter than half a policy step ({self.policy_dt} s): no push would happen")
        self.episode_steps = np.zeros(n, dtype=np.int64)

        self._bind_views()
        self.joint_acc = np.zeros((n, robot.num_dof))
        self._prev_joint_vel = np.zeros((n, robot.num_dof))
        self.foot_force = np.zeros((n, 2, 3))
        self.foot_contact = np.zeros((n, 2), dtype=bool)
        self.foot_ground = np.zeros((n, 2))
        self.diverged = np.zeros(n, dtype=bool)
        self.targets = np.zeros((n, robot.num_dof))
        # The robot's weight (N) under each world's drawn link masses: foot forces are read in it.
        robot_bodies = m.body_rootid == m.body_rootid[m.body(robot.base_name).id]
        self._link_weights = np.where(robot_bodies, -m.opt.gravity[2] * m.body_mass, 0.0)[1:]
        self.weight = np.zeros(n)
        self._nominal = self._randomizer.nominal(m)  # what a reset with randomisation off writes
        for name, value in self._nominal.items():
            setattr(self, name, np.repeat(np.asarray(value, dtype=float)[None], n, axis=0))
        self._bind_kernel_arrays()
        self.reset()

    # ---------------------------------------------------------------------------------- layout
    def _check_layout(self) -> None:
        m, r = self.model, self.robot
        if m.njnt < 1 or m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("the robot's first joint must be its free base joint")
        adr = [m.jnt_qposadr[m.joint(name).id] for name in r.joint_names]
        if adr != list(range(7, 7 + r.num_dof)) or m.nu != r.num_dof:
            raise ValueError("robot joints must follow the base in qpos, one actuator each, in order")
        act_joint = [m.joint(int(m.actuator_trnid[a, 0])).name for a in range(m.nu)]
        if tuple(act_joint) != r.joint_names:
            raise ValueError("actuator order must equal the robot's joint order")
        imu = m.site("imu")
        if m.site_bodyid[imu.id] != m.body(r.base_name).id or not np.allclose(m.site_quat[imu.id], [1, 0, 0, 0]):
            raise ValueError("the IMU site must sit on the base body, unrotated (its axes the base's)")

    def _sensor(self, name: str) -> slice:
        sid = self.model.sensor(name).id
        adr, dim = self.model.sensor_adr[sid], self.model.sensor_dim[sid]
        return slice(adr, adr + dim)

    def _bind_views(self) -> None:
        m, nq = self.model, self.model.nq
        q0, v0 = 1, 1 + nq  # FULLPHYSICS = [time, qpos, qvel, act, ...]
        s = self._state
        self.time = s[:, 0]
        self.qpos, self.qvel = s[:, q0:q0 + nq], s[:, v0:v0 + m.nv]
        self.base_pos, self.base_quat = self.qpos[:, 0:3], self.qpos[:, 3:7]
        self.joint_pos = self.qpos[:, 7:]
        self.base_lin_vel_world = self.qvel[:, 0:3]
        self.joint_vel = self.qvel[:, 6:]
        sens = self._traj_sens[:, -1]  # the last substep's sensors
        # The gyro at the final state: the free joint's angular velocity is in the base frame.
        self.base_ang_vel = self.qvel[:, 3:6]
        self.base_lin_vel = np.zeros((self.num_worlds, 3))  # the velocimeter's, see kernels.read_sensors
        self.foot_pos = np.zeros((self.num_worlds, 2, 3))
        self.foot_vel = np.zeros((self.num_worlds, 2, 3))
        torque = [self._sensor(f"{a}_torque") for a in self.robot.joint_names]
        self.torque = sens[:, torque[0].start:torque[-1].stop]

    def _bind_kernel_arrays(self) -> None:
        """The arrays :mod:`.kernels` works on, held once (rebuilt after unpickling)."""
        m = self.model
        feet = ("left", "right")
        heights, centre, half = ground_grid(m)  # not kept: snapshots would copy a whole heightfield
        self._arrays = hold(kernels.SimArrays(
            state=self._state, traj_state=self._traj_state, traj_sens=self._traj_sens,
            control=self._control, target_history=self._history, lag=self._lag,
            delay_substeps=self.delay_substeps,
            targets=self.targets, expected_time=self._expected_time,
            episode_steps=self.episode_steps, joint_acc=self.joint_acc,
            prev_joint_vel=self._prev_joint_vel, base_lin_vel=self.base_lin_vel,
            foot_pos=self.foot_pos, foot_vel=self.foot_vel, foot_force=self.foot_force,
            foot_contact=self.foot_contact, foot_ground=self.foot_ground, diverged=self.diverged,
            imu_pos=m.site_pos[m.site("imu").id].copy(),
            foot_pos_adr=np.array([self._sensor(f"{f}_sole_pos").start for f in feet]),
            foot_vel_adr=np.array([self._sensor(f"{f}_sole_vel").start for f in feet]),
            foot_force_adr=np.array([self._sensor(f"{f}_foot_force").start for f in feet]),
            ground_heights=heights, ground_centre=centre, ground_half=half,
            nq=m.nq, nv=m.nv, push_every=self._push_every, policy_dt=self.policy_dt,
            physics_dt=self.dt, max_speed=MAX_SPEED, contact_threshold=CONTACT_THRESHOLD))
        self._before_rollout = compiled_for(kernels.before_rollout, self._arrays, self.targets, self._head)
        self._after_rollout = compiled_for(kernels.after_rollout, self._arrays)

    # ----------------------------------------------------------------------------------- reset
    def default_qpos(self) -> np.ndarray:
        """The standing pose: base at standing height, upright, joints at the default pose."""
        q = np.zeros(self.model.nq)
        q[2] = self.robot.base_height
        q[3] = 1.0
        q[7:] = self.robot.default_pose
        return q

    def reset(self, worlds: Optional[Sequence[int] | np.ndarray] = None, *,
              qpos: Optional[np.ndarray] = None, qvel: Optional[np.ndarray] = None) -> np.ndarray:
        """Reset the given worlds (all by default); resample their randomisation.

        ``qpos``/``qvel`` optionally give the start state per reset world ([k, nq] / [k, nv]).
        Returns the indices of the worlds that were reset.
        """
        self.check_open("reset()")
        ids = self._world if worlds is None else self.world_ids(worlds)
        k, m = len(ids), self.model
        if qpos is None:
            q = np.empty((k, m.nq))
            q[:] = self.default_qpos()
        else:
            q = self._checked(qpos, (k, m.nq), "qpos")
        v = np.zeros((k, m.nv)) if qvel is None else self._checked(qvel, (k, m.nv), "qvel")
        # A term that is off draws nothing: its worlds get the nominal value (shared model).
        drawn = self._randomizer.sample(self.rng, k)
        for name in DYNAMICS_FIELDS:
            getattr(self, name)[ids] = drawn.get(name, self._nominal[name])
        self.weight[ids] = self.mass_scale[ids] @ self._link_weights
        delay = drawn.get("control_delay")
        self.delay_substeps[ids] = 0 if delay is None else np.round(delay / self.dt)
        for j, w in enumerate(ids):
            self._apply_dynamics(w)
            self._write_state(w, q[j], v[j])
        kernels.after_reset(self._arrays, ids, q)
        return ids

    def world_ids(self, worlds: Sequence[int] | np.ndarray) -> np.ndarray:
        """``worlds`` as checked int64 indices; a ValueError for a boolean mask (cast to int,
        [F, F, T] would name worlds 0, 0, 1), non-integer indices or an index out of range."""
        given = np.asarray(worlds)
        if given.dtype == bool:
            raise ValueError("worlds: give indices (e.g. np.flatnonzero(mask)), not a boolean mask")
        if given.size and given.dtype.kind not in "iu":  # 2.7 would name world 2, "2" world 2
            raise ValueError(f"worlds: give integer indices, got {given.dtype} {given.reshape(-1)[:4].tolist()}")
        ids = given.astype(np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_worlds):
            raise ValueError(f"worlds: indices must be in [0, {self.num_worlds}), got {ids.tolist()}")
        return ids

    def _write_state(self, w: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set one world's state and compute its sensors at that state (mj_forward), with the
        servos already holding the start pose (the reset targets), as they will in the next step."""
        d, m = self._scratch, self.models[w]
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.ctrl[:] = qpos[7:]
        mujoco.mj_forward(m, d)
        mujoco.mj_getState(m, d, self._state[w], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._traj_sens[w, -1] = d.sensordata

    @staticmethod
    def _checked(value, shape, name: str) -> np.ndarray:
        arr = kernel_input(value, shape, name)  # a reset's kernel is compiled for this layout only
        if not np.isfinite(arr).all():
            raise ValueError(f"{name}: contains NaN or inf")
        return arr

    # ------------------------------------------------------------------------------------ step
    def step(self, targets: np.ndarray) -> None:
        """Advance every world by one policy step towards joint position ``targets`` [N, dof] (rad)."""
        self.check_open()
        targets = kernel_input(targets, self.targets.shape, "targets")
        head = (self._head + 1) % self._depth
        status = self._before_rollout(self._arrays, targets, head)
        if status == kernels.NOT_FINITE:
            raise ValueError("targets: contains NaN or inf")
        self._head = head
        if status == kernels.PUSH_DUE:
            self._apply_pushes()
        self._pool.rollout(self.models, self._datas, self._state, self._control,
                           skip_checks=True, nstep=self.nsub, state=self._traj_state,
                           sensordata=self._traj_sens)
        if self._after_rollout(self._arrays):
            self.reset(np.flatnonzero(self.diverged))

    def _apply_pushes(self) -> None:
        """A horizontal kick of ``push_velocity`` in a random direction, every ``push_interval``."""
        due = np.flatnonzero((self.episode_steps > 0) & (self.episode_steps % self._push_every == 0))
        angle = self.rng.uniform(0.0, 2 * np.pi, size=due.size)
        self.qvel[due, 0] += self.randomization.push_velocity * np.cos(angle)
        self.qvel[due, 1] += self.randomization.push_velocity * np.sin(angle)

    def state_dict(self) -> dict:
        """Everything needed to continue exactly from here (physics, delays, randomisation, RNG)."""
        return snapshot.take(self, scalars=("_head",))

    def _snapshot_fields(self) -> dict:
        """How a snapshot maps onto the simulator: its scalar (a slot of the target ring), the
        fields it no longer has, the fields it derives."""
        return dict(scalars={"_head": self._depth}, retired=RETIRED_STATE, derived=("weight", "foot_ground"))

    def check_state_dict(self, state: dict) -> None:
        """A ValueError if ``state`` is not a snapshot this simulator can load; changes nothing."""
        snapshot.check(self, state, **self._snapshot_fields())

    def load_state_dict(self, state: dict) -> None:
        snapshot.restore(self, state, **self._snapshot_fields())
        self.weight[:] = self.mass_scale @ self._link_weights  # snapshots before it was kept
        for w in range(self.num_worlds):
            self._apply_dynamics(w)
        kernels.read_sensors(self._arrays)  # the ground under the soles, which older snapshots lack

    def _apply_dynamics(self, w: int) -> None:
        """Write world ``w``'s drawn dynamics (friction, masses, CoM, gains) into its model."""
        if self._randomizer.touches_model:
            self._randomizer.write(self.models[w], {name: getattr(self, name)[w]
                                                    for name in DYNAMICS_FIELDS})

    @property
    def physics_state(self) -> np.ndarray:
        """[N, nstate] full physics state (mjSTATE_FULLPHYSICS) of every world, read-only view."""
        view = self._state.view()
        view.setflags(write=False)
        return view

    def _new_pool(self) -> mujoco.rollout.Rollout:
        return mujoco.rollout.Rollout(nthread=0 if self.nthread == 1 else self.nthread)

    def check_open(self, call: str = "step()") -> None:
        """A RuntimeError once :meth:`close` has run: a closed simulator cannot step or reset."""
        if self._pool is None:
            raise RuntimeError(f"{call} on a closed simulator (its env was closed)")

    def close(self) -> None:
        """Stop the thread pool (also happens when the object is collected)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    # Pickling (SuperSuit's vector envs and subprocess workers copy envs that way): the thread pool
    # and the kernels' entry points cannot be pickled, and the state views would come back as
    # detached copies, so all are rebuilt.
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in _REBUILT}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._nominal = self._randomizer.nominal(self.model)
        self._pool = self._new_pool()
        self._bind_views()
        self._bind_kernel_arrays()
        kernels.read_sensors(self._arrays)

    def __repr__(self) -> str:
        return (f"BatchSim({self.robot.name!r}, num_worlds={self.num_worlds}, nthread={self.nthread}, "
                f"dt={self.dt}x{self.nsub}, terrain={self.terrain!r})")
