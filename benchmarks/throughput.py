"""Throughput of BatchSim against the raw physics limit of the same model, measured in one run.

Why: BatchSim promises "no Python in the physics inner loop". The honest test of that promise is a
ratio, not an absolute number: policy-steps/s of ``BatchSim.step`` (plus the env-side work of
resetting fallen worlds) over the policy-steps/s of the bare ``mujoco.rollout`` call that does the
same physics on the same compiled model and per-world model list with no env work at all. Both are
timed in the same process, interleaved, so machine noise hits both alike.

Every measurement is a *row kind*: a named function that takes a :class:`Setup` (one cell: robot,
N worlds, threads, randomisation, with its BatchSim already built) and returns a :class:`Stepper`.
To add a row, write such a function and append it to ``ROW_KINDS`` (``worlds=`` limits it to some
N). The env front-ends (TorchRL at N = 64, 256; PettingZoo and the MaMuJoCo peer at N = 1) are
row kinds too. Ours are compared with BatchSim replaying their own episodes in the same cell (the
``BatchSim in the env's episodes`` row): the BatchSim row's episodes (random targets, restarts at
half height) are cheaper physics, so against it an env's overhead would include physics it does
not add.

    python benchmarks/throughput.py --robot all
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import platform
import shlex
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import mujoco
import mujoco.rollout
import numpy as np

from jaeger_marl.atomic import atomic_write
from jaeger_marl.robots import ROBOT_NAMES, get_robot
from jaeger_marl.sim import BatchSim, Randomization
from provenance import LoadMeter, git_revision, machine, results_file, wait_for_quiet

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results" / "throughput.md"
TARGET_RATIO, TARGET_WORLDS, TARGET_THREADS = 0.9, 64, 2  # the acceptance point
RANDOMIZED_CELL = (64, 2)  # (N, threads) of the extra row with the paper's randomisation on
TARGET_BANK = 64  # distinct random target batches, cycled (so the policy's RNG is not timed)
WARMUP_ROBOT_SECONDS = 3.0  # the stepped rows' warm-up; open-loop worlds fall about once per 1.5 s
FALL_FRACTION = 0.5  # a world is fallen when its base is below this fraction of standing height
# The idle-gap row's busy-wait per N: about the env rows' own work per step on the development
# machines (PettingZoo at N = 1: 26-55 µs; TorchRL at N = 64: 0.9-1.3 ms).
IDLE_GAP_S = {1: 50e-6, 64: 1e-3}
ENV_EPISODES = "BatchSim in the env's episodes"  # the env rows' baseline row
ENV_EPISODE_WORLD_STEPS = 20_000  # world steps recorded past the warm-up: about 300 episodes
ENV_EPISODE_MIN_STEPS = 200
ENV_EPISODE_CHECK_EVERY = 25  # steps between the states a replay is checked against (a reset
# puts a world back in its start state, so a divergence shows only until the world's next reset)


# ------------------------------------------------------------------------------------ cells


@dataclass(frozen=True)
class Cell:
    """One point of the grid: which robot, how many worlds, how many threads, randomisation."""

    robot: str
    worlds: int
    threads: int
    randomize: bool


@dataclass
class Setup:
    """What every row kind of one cell shares: the BatchSim (its compiled scene and per-world
    model list are the limit's too), a bank of random PD targets and the limit's call length."""

    cell: Cell
    sim: BatchSim
    targets: np.ndarray  # [TARGET_BANK, N, dof] PD targets around the default pose, rad
    limit_steps: int  # K: policy steps per rollout call of the rollout-only rows
    seed: int


@dataclass
class Stepper:
    """One unit of timed work. ``step()`` does it and returns how many world policy steps it
    covered (N for one BatchSim.step, N*K for one K-step rollout call)."""

    step: Callable[[], int]
    notes: Callable[[], str] = lambda: ""  # free text for the table's notes column
    close: Callable[[], None] = lambda: None
    warmup_calls: int = 1  # at least this many untimed calls before timing
    timing_starts: Callable[[], None] = lambda: None  # called after the warm-up (notes count from here)
    sim_step_us: Callable[[], Optional[float]] = lambda: None  # mean BatchSim.step, if the row has one


@dataclass(frozen=True)
class RowKind:
    name: str
    build: Callable[[Setup], Stepper]
    what: str  # one line for the results file: what exactly is timed
    worlds: Optional[tuple[int, ...]] = None  # the N it applies to (None: every N)
    physics_of: str = "BatchSim"  # the row that runs this row's physics alone: its baseline

    def applies(self, cell: "Cell") -> bool:
        return self.worlds is None or cell.worlds in self.worlds


def make_setup(cell: Cell, limit_steps: int, seed: int) -> Setup:
    """Build the cell's BatchSim and its random targets: default pose + action_scale * U(-1, 1),
    as ``jaeger-marl simulate`` does."""
    robot = get_robot(cell.robot)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(TARGET_BANK, cell.worlds, robot.num_dof))
    targets = robot.default_pose + robot.action_scale * actions
    return Setup(cell, cell_sim(cell, seed), targets, limit_steps, seed)


def cell_sim(cell: Cell, seed: int) -> BatchSim:
    randomization = Randomization() if cell.randomize else Randomization.off()
    return BatchSim(get_robot(cell.robot), cell.worlds, nthread=cell.threads,
                    randomization=randomization, seed=seed)


# ------------------------------------------------------------------------------- row kinds


def rollout_nthread(threads: int) -> int:
    """The ``Rollout(nthread=...)`` BatchSim uses for ``threads``: 1 means the calling thread (0)."""
    return 0 if threads == 1 else threads


def standing_state(sim: BatchSim) -> np.ndarray:
    """[N, nstate] full-physics state of every world standing at the default pose, at rest."""
    m = sim.model
    data = mujoco.MjData(m)
    data.qpos[:] = sim.default_qpos()
    state = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return np.tile(state, (sim.num_worlds, 1))


class CallTimer:
    """Adds up the time of ``owner.method``'s calls. On a BatchSim's ``step`` (physics plus
    BatchSim's bookkeeping) it lets a row say how much of its step is physics and whether that
    physics ran slower than in the BatchSim row: work between steps evicts MuJoCo's data from the
    caches, and on a shared host mere time away from the physics costs too (the idle-gap row)."""

    def __init__(self, owner, method: str = "step"):
        self.restart()
        inner = getattr(owner, method)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            out = inner(*args, **kwargs)
            self.seconds += time.perf_counter() - start
            self.calls += 1
            return out

        setattr(owner, method, timed)

    def restart(self) -> None:
        self.seconds, self.calls = 0.0, 0

    def mean_us(self) -> float:
        return self.seconds / max(1, self.calls) * 1e6


class EnvStepSplit:
    """An env row's steps split into its BatchSim.step calls and the env's own work, and how much
    of that the task's resets took, timed from the end of the warm-up (means over the timed
    rounds, like the BatchSim row's note)."""

    def __init__(self, task):
        self.sim_steps = CallTimer(task.sim, "step")
        self.resets = CallTimer(task, "reset")
        self.restart()

    def restart(self) -> None:
        self.sim_steps.restart()
        self.resets.restart()
        self.env_seconds, self.steps = 0.0, 0

    def add(self, seconds: float) -> None:
        self.env_seconds += seconds
        self.steps += 1

    def note(self) -> str:
        per_step = 1e6 / max(1, self.steps)
        own = (self.env_seconds - self.sim_steps.seconds) * per_step
        return (f"mean per step: {self.sim_steps.mean_us():.0f} µs in BatchSim.step, {own:.0f} µs the env's "
                f"own work ({self.resets.seconds * per_step:.0f} µs of it resets)")


def warmup_steps(sim: BatchSim) -> int:
    """Steps of WARMUP_ROBOT_SECONDS of robot time: past the first falls, so the timed steps see
    the steady fall-and-reset cycle at every N (not only the standing start at large N)."""
    return int(WARMUP_ROBOT_SECONDS / sim.policy_dt)


def fall_height(sim: BatchSim) -> float:
    """The base height (m) below which the BatchSim and rollout rows restart a world."""
    return FALL_FRACTION * sim.robot.base_height


def resets_note(sim: BatchSim, count: dict[str, int]) -> str:
    """Falls per world and second of robot time, warm-up included: the physics regime measured."""
    robot_seconds = sim.num_worlds * sim.policy_dt * max(1, count["steps"])
    return f"{count['resets'] / robot_seconds:.2f} resets per world-second"


def rollout_stepper(setup: Setup, steps_per_call: int, random_targets: bool = False) -> Stepper:
    """Bare ``Rollout.rollout`` calls over all worlds into preallocated outputs, checks skipped:
    physics and nothing else. Each call covers ``steps_per_call`` policy steps and continues
    from the previous call's last state.

    Constant control (the default pose): every K policy steps all worlds restart standing; with
    ``steps_per_call = K`` this is the physics limit. ``random_targets``: one call per policy step
    with BatchSim's targets, and a fallen world restarts standing: BatchSim's physics regime
    with none of its work, so BatchSim / this isolates the env work.
    """
    sim, k = setup.sim, setup.limit_steps
    if random_targets and steps_per_call != 1:
        raise ValueError("random targets need one call per policy step")
    m, n, nstep = sim.model, sim.num_worlds, sim.nsub * steps_per_call
    pool = mujoco.rollout.Rollout(nthread=rollout_nthread(setup.cell.threads))
    datas = [mujoco.MjData(m) for _ in range(setup.cell.threads)]
    standing = standing_state(sim)
    state0 = standing.copy()
    control = np.tile(sim.robot.default_pose, (n, nstep, 1))
    state = np.empty((n, nstep, standing.shape[1]))
    sensordata = np.empty((n, nstep, m.nsensordata))
    base_z = 1 + 2  # FULLPHYSICS state = [time, qpos (x, y, z, ...), ...]
    fallen_below = fall_height(sim)
    calls_per_restart, calls = k // steps_per_call, itertools.count()
    count = {"steps": 0, "resets": 0}

    def step() -> int:
        call = next(calls)
        if random_targets:
            control[:] = setup.targets[call % len(setup.targets)][:, None, :]
        elif call % calls_per_restart == 0:
            state0[:] = standing
        pool.rollout(sim.models, datas, state0, control, skip_checks=True, nstep=nstep,
                     state=state, sensordata=sensordata)
        if random_targets or calls_per_restart > 1:  # the next call continues this one
            state0[:] = state[:, -1]
        if random_targets:
            fallen = state0[:, base_z] < fallen_below
            state0[fallen] = standing[fallen]
            count["steps"] += 1
            count["resets"] += int(fallen.sum())
        return n * steps_per_call

    if not random_targets:
        return Stepper(step=step, close=pool.close)
    return Stepper(step=step, close=pool.close, notes=lambda: resets_note(sim, count),
                   warmup_calls=warmup_steps(sim))


def physics_limit(setup: Setup) -> Stepper:
    """The reference: K policy steps of constant control in a single call."""
    return rollout_stepper(setup, setup.limit_steps)


def rollout_per_policy_step(setup: Setup) -> Stepper:
    """Diagnostic: the limit's physics cut into one call per policy step, as any env must.
    Limit -> this = the price of a thread-pool round trip (and a cold solver warm start) per
    step, which BatchSim cannot avoid."""
    return rollout_stepper(setup, 1)


def rollout_random_targets(setup: Setup) -> Stepper:
    """Diagnostic: one call per policy step with BatchSim's random targets and fall restarts.
    This -> BatchSim = BatchSim's own work (target bookkeeping, reads, checks, resets)."""
    return rollout_stepper(setup, 1, random_targets=True)


def batchsim_step(setup: Setup, idle_gap: float = 0.0) -> Stepper:
    """``BatchSim.step`` with random targets, then reset of fallen worlds, as the CLI does;
    ``idle_gap``: then busy-wait that many seconds in Python (the idle-gap row)."""
    sim = setup.sim
    fallen_below = fall_height(sim)
    count = {"steps": 0, "resets": 0}
    sim_steps = CallTimer(sim, "step")

    def step() -> int:
        sim.step(setup.targets[count["steps"] % len(setup.targets)])
        count["steps"] += 1
        fallen = np.flatnonzero(sim.base_pos[:, 2] < fallen_below)
        if fallen.size:
            sim.reset(fallen)
            count["resets"] += fallen.size
        if idle_gap:
            until = time.perf_counter() + idle_gap
            while time.perf_counter() < until:
                pass
        return sim.num_worlds

    return Stepper(step=step, notes=lambda: f"{resets_note(sim, count)}; mean {sim_steps.mean_us():.0f} µs "
                                            f"per BatchSim.step",
                   warmup_calls=warmup_steps(sim), timing_starts=sim_steps.restart,
                   sim_step_us=sim_steps.mean_us)


def batchsim_idle_gap(setup: Setup) -> Stepper:
    """Diagnostic: the BatchSim row plus a pure-Python busy-wait of about an env's own work after
    every step. The wait touches almost no memory, so what it adds to the BatchSim.step time is
    the host's charge for time spent away from the physics (caches and idle cores going cold),
    which an env's own work pays on top of its own cost. Its own BatchSim, so that each row's
    step timer counts only its own steps."""
    sim = cell_sim(setup.cell, setup.seed)
    stepper = batchsim_step(replace(setup, sim=sim), IDLE_GAP_S[setup.cell.worlds])
    return replace(stepper, close=sim.close)


def action_bank(setup: Setup) -> np.ndarray:
    """The cell's random targets as actions in [-1, 1] (what a policy would send an env)."""
    robot = setup.sim.robot
    return (setup.targets - robot.default_pose) / robot.action_scale


def task_options(setup: Setup) -> dict:
    c = setup.cell
    return {"randomization": "paper" if c.randomize else "off", "nthread": c.threads}


@dataclass
class EnvEpisodes:
    """The physics of the env rows' episodes, to replay without the env: the PD targets that a
    ``WbcTask`` of the cell issued for the cell's actions, the worlds it reset after each step,
    and the simulator's snapshots to replay them from, with states to check the replay against."""

    start: dict  # the task's BatchSim.state_dict() before the first step
    targets: np.ndarray  # [steps, N, dof] PD targets of each step, rad
    resets: list[np.ndarray]  # the worlds reset after each step
    rejoin: int  # a replay at the end goes on from this step (the end of the warm-up)
    rejoin_from: dict  # BatchSim.state_dict() before step ``rejoin``
    states: dict[int, np.ndarray]  # steps done -> the physics state then (every few steps)


def record_env_episodes(setup: Setup) -> EnvEpisodes:
    """Step a ``WbcTask`` as the env rows do: root mode, the cell's options, seeded with the
    cell's seed, the action bank in float32 (what the rows send), finished worlds reset after each
    step. ``ENV_EPISODE_WORLD_STEPS`` world steps past the warm-up, at least
    ``ENV_EPISODE_MIN_STEPS`` steps: a few hundred episodes, cycled by the replay."""
    from jaeger_marl.task import TaskConfig, WbcTask

    c = setup.cell
    rejoin = warmup_steps(setup.sim)
    steps = rejoin + max(ENV_EPISODE_MIN_STEPS, ENV_EPISODE_WORLD_STEPS // c.worlds)
    task = WbcTask(c.robot, c.worlds, TaskConfig.from_kwargs(mode="root", **task_options(setup)),
                   seed=setup.seed)
    actions = action_bank(setup).astype(np.float32)
    targets = np.empty((steps, *task.sim.targets.shape))
    resets, states, start = [], {}, task.sim.state_dict()
    try:
        for k in range(steps):
            if k == rejoin:
                rejoin_from = task.sim.state_dict()
            task.step(actions[k % TARGET_BANK])
            targets[k] = task.sim.targets
            resets.append(task.reset(np.flatnonzero(task.terminated | task.truncated)))
            if (k + 1) % ENV_EPISODE_CHECK_EVERY == 0 or k + 1 in (rejoin, steps):
                states[k + 1] = task.sim.physics_state.copy()
        return EnvEpisodes(start, targets, resets, rejoin, rejoin_from, states)
    finally:
        task.close()


def batchsim_env_episodes(setup: Setup, episodes: Optional[EnvEpisodes] = None) -> Stepper:
    """``BatchSim.step`` replaying the env rows' episodes (:func:`record_env_episodes`) on a
    BatchSim of its own: their physics with none of the env's work, the baseline of their
    targets. At the end of the recording it goes on from the end of the warm-up. It raises if the
    replay leaves the recorded states (checked every ``ENV_EPISODE_CHECK_EVERY`` steps)."""
    episodes = episodes or record_env_episodes(setup)
    sim = cell_sim(setup.cell, setup.seed)
    sim.load_state_dict(episodes.start)
    sim_steps = CallTimer(sim, "step")
    count = {"next": 0, "steps": 0, "resets": 0, "passes": 0}

    def step() -> int:
        k = count["next"]
        sim.step(episodes.targets[k])
        if episodes.resets[k].size:
            sim.reset(episodes.resets[k])
            count["resets"] += episodes.resets[k].size
        count["steps"] += 1
        k += 1
        expected = episodes.states.get(k)
        if expected is not None and not np.array_equal(sim.physics_state, expected):
            raise RuntimeError(f"the replay of the env's episodes left the recording at step {k}")
        if k == len(episodes.targets):
            sim.load_state_dict(episodes.rejoin_from)
            k, count["passes"] = episodes.rejoin, count["passes"] + 1
        count["next"] = k
        return sim.num_worlds

    def notes() -> str:
        return (f"{resets_note(sim, count)}; mean {sim_steps.mean_us():.0f} µs per BatchSim.step; "
                f"{len(episodes.targets)} recorded steps, full passes: {count['passes']}, in the recorded "
                f"states (checked every {ENV_EPISODE_CHECK_EVERY} steps)")

    return Stepper(step=step, notes=notes, close=sim.close, warmup_calls=episodes.rejoin,
                   timing_starts=sim_steps.restart, sim_step_us=sim_steps.mean_us)


def torchrl_env_step(setup: Setup, transformed: bool = False) -> Stepper:
    """The native batched TorchRL env: set both groups' actions, ``step_and_maybe_reset``;
    ``transformed``: inside a ``TransformedEnv`` with no transform (TorchRL's generic path)."""
    import torch
    from torchrl.envs import TransformedEnv

    from jaeger_marl.envs.torchrl_env import HumanoidWbcTorchEnv

    c, actions = setup.cell, action_bank(setup)
    base = HumanoidWbcTorchEnv(c.robot, "root", c.worlds, seed=setup.seed, **task_options(setup))
    env = TransformedEnv(base) if transformed else base
    bank = {g: torch.as_tensor(actions[:, :, idx], dtype=torch.float32).unsqueeze(2)
            for g, idx in base.groups.items()}
    state = {"td": env.reset(), "steps": 0}
    split = EnvStepSplit(base.task)

    def step() -> int:
        start = time.perf_counter()
        td, k = state["td"], state["steps"] % TARGET_BANK
        for group, values in bank.items():
            td.set((group, "action"), values[k])
        _, state["td"] = env.step_and_maybe_reset(td)
        state["steps"] += 1
        split.add(time.perf_counter() - start)
        return c.worlds

    return Stepper(step=step, close=env.close, notes=split.note, timing_starts=split.restart,
                   warmup_calls=warmup_steps(setup.sim),
                   sim_step_us=split.sim_steps.mean_us)


def pettingzoo_env_step(setup: Setup) -> Stepper:
    """The PettingZoo ParallelEnv (one world): an action dict per step, reset when done."""
    from jaeger_marl.envs import humanoid_wbc_v0

    c, actions = setup.cell, action_bank(setup)
    env = humanoid_wbc_v0.parallel_env(c.robot, "root", **task_options(setup))
    env.reset(seed=setup.seed)
    bank = [{g: actions[k, 0, idx].astype(np.float32) for g, idx in env.groups.items()}
            for k in range(TARGET_BANK)]
    count = {"steps": 0, "resets": 0}
    sim = env.task.sim
    split = EnvStepSplit(env.task)

    def step() -> int:
        start = time.perf_counter()
        _, _, term, trunc, _ = env.step(bank[count["steps"] % TARGET_BANK])
        count["steps"] += 1
        if term["upper"] or trunc["upper"]:
            env.reset()
            count["resets"] += 1
        split.add(time.perf_counter() - start)
        return 1

    return Stepper(step=step, notes=lambda: f"{resets_note(sim, count)}; {split.note()}", close=env.close,
                   timing_starts=split.restart, warmup_calls=warmup_steps(setup.sim),
                   sim_step_us=split.sim_steps.mean_us)


def mamujoco_peer_step(setup: Setup) -> Stepper:
    """Peer: Gymnasium-Robotics' MaMuJoCo Humanoid "9|8" ParallelEnv, random actions, reset when
    done (a different robot and model: a reference point for a PettingZoo MuJoCo env's rate).
    Needs ``pip install gymnasium-robotics``, which only this benchmark uses."""
    try:
        from gymnasium_robotics import mamujoco_v1
    except ImportError as exc:
        raise SystemExit("the MaMuJoCo row needs `pip install gymnasium-robotics` "
                         "(or leave it out with --kinds)") from exc
    env = mamujoco_v1.parallel_env("Humanoid", "9|8")
    env.reset(seed=setup.seed)
    rng = np.random.default_rng(setup.seed)
    bank = [{a: rng.uniform(-0.4, 0.4, env.action_space(a).shape).astype(np.float32) for a in env.agents}
            for _ in range(TARGET_BANK)]
    count = {"steps": 0}

    def step() -> int:
        _, _, term, trunc, _ = env.step(bank[count["steps"] % TARGET_BANK])
        count["steps"] += 1
        if any(term.values()) or any(trunc.values()):
            env.reset()
        return 1

    return Stepper(step=step, close=env.close,
                   notes=lambda: "different model: compare its rate with the PettingZoo env row; "
                                 "its ratio column is against the H1/H1-2 limit")


REFERENCE = RowKind(
    "physics limit", physics_limit,
    "one `Rollout(nthread).rollout` call over the N worlds for decimation x K substeps, constant "
    "control = default pose, from the standing state; preallocated state/sensordata outputs, "
    "`skip_checks=True`; the cell's `sim.model` and `sim.models`")
ROW_KINDS: list[RowKind] = [
    RowKind("BatchSim", batchsim_step,
            "`BatchSim.step(targets)` with random targets around the default pose, then "
            "`sim.reset(fallen)` for worlds whose base is below half the standing height "
            "(env work that counts)"),
    RowKind("BatchSim + idle gap", batchsim_idle_gap,
            "diagnostic: the BatchSim row with a pure-Python busy-wait after every step ("
            + ", ".join(f"{gap * 1e6:g} µs at N = {n}" for n, gap in IDLE_GAP_S.items())
            + ", about the env rows' own work); its BatchSim.step time against the BatchSim row's "
            "is what the host charges for time away from the physics", worlds=tuple(IDLE_GAP_S)),
    RowKind("rollout per step", rollout_per_policy_step,
            "diagnostic: the limit's constant-control physics as K chained calls of one policy "
            "step (decimation substeps) each, no env work; its gap to the limit is the cost of one "
            "thread-pool round trip per policy step, which every front-end pays"),
    RowKind("rollout per step (random targets + falls)", rollout_random_targets,
            "diagnostic: chained one-step calls driven by BatchSim's random targets, a fallen "
            "world's state set back to standing in numpy, no other work; BatchSim's physics "
            "regime without BatchSim, so BatchSim / this = BatchSim's own overhead, and this / "
            "rollout per step = the extra physics cost of random targets and falls"),
    RowKind(ENV_EPISODES, batchsim_env_episodes,
            "`BatchSim.step` replaying the env rows' episodes: the PD targets and resets that a "
            "`WbcTask` of the cell (root mode, the same options, seed and actions) issued, "
            "recorded before timing, on a BatchSim of its own started from the task's snapshot. "
            "The physics of the env rows with none of their work, so their targets are measured "
            "against it; the replay is checked to reproduce the recorded states exactly",
            worlds=(1, 64, 256)),
    RowKind("TorchRL env", torchrl_env_step,
            "`HumanoidWbcTorchEnv` (root mode, same robot, N, threads, randomisation): actions from "
            "the same random targets, `step_and_maybe_reset` (observations, rewards, partial "
            "resets, tensordicts); compare with the `BatchSim in the env's episodes` row of the cell",
            worlds=(64, 256),
            physics_of=ENV_EPISODES),
    RowKind("TorchRL env in a TransformedEnv", lambda setup: torchrl_env_step(setup, transformed=True),
            "the TorchRL env row's env inside `TransformedEnv(env)` (no transform): the wrapper runs "
            "TorchRL's generic `step_and_maybe_reset` (a masked merge of every leaf at partial "
            "resets), not the env's own", worlds=(64,), physics_of=ENV_EPISODES),
    RowKind("PettingZoo env", pettingzoo_env_step,
            "`humanoid_wbc_v0.parallel_env` (root mode, one world): an action dict per step, "
            "`reset()` when the episode ends; compare with the `BatchSim in the env's episodes` row",
            worlds=(1,), physics_of=ENV_EPISODES),
    RowKind("MaMuJoCo Humanoid 9|8 (peer)", mamujoco_peer_step,
            "Gymnasium-Robotics `mamujoco_v1.parallel_env(\"Humanoid\", \"9|8\")`, random actions, "
            "reset when done; a different model (Gymnasium Humanoid-v5, frame_skip 5), a reference "
            "point for the PettingZoo env row", worlds=(1,)),
]


# ---------------------------------------------------------------------------------- timing


def run_for(stepper: Stepper, seconds: float, min_calls: int = 1) -> tuple[int, float]:
    """Call ``stepper.step`` until ``seconds`` of wall time have passed and at least ``min_calls``
    calls were made; return (world policy steps done, elapsed seconds)."""
    done, calls, start = 0, 0, time.perf_counter()
    while True:
        done += stepper.step()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and calls >= min_calls:
            return done, elapsed


@dataclass
class Measured:
    rates: list[float] = field(default_factory=list)  # world policy steps / s, one per round

    @property
    def rate(self) -> float:
        """Best round: other load on the machine only ever slows a CPU-bound loop down."""
        return float(max(self.rates))


def measure_cell(setup: Setup, kinds: list[RowKind], seconds: float, rounds: int,
                 warmup: float) -> dict[str, tuple[Measured, str, Optional[float]]]:
    """Warm every stepper up, then time them in ``rounds`` interleaved rounds of
    ``seconds / rounds`` each, so slow drifts of the machine affect all kinds alike."""
    steppers = {kind.name: kind.build(setup) for kind in kinds}
    try:
        for stepper in steppers.values():
            run_for(stepper, warmup, stepper.warmup_calls)
            stepper.timing_starts()
        results = {name: Measured() for name in steppers}
        for _ in range(rounds):
            for name, stepper in steppers.items():
                done, elapsed = run_for(stepper, seconds / rounds)
                results[name].rates.append(done / elapsed)
        return {name: (results[name], steppers[name].notes(), steppers[name].sim_step_us())
                for name in steppers}
    finally:
        for stepper in steppers.values():
            stepper.close()


# ----------------------------------------------------------------------------------- report


@dataclass
class Row:
    cell: Cell
    kind: str
    rate: float
    limit: float
    notes: str
    other_load: Optional[float] = None  # cores used by other processes during the cell
    sim_step_us: Optional[float] = None  # mean BatchSim.step inside the row, where it has one

    @property
    def ratio(self) -> float:
        return self.rate / self.limit


def header(args: argparse.Namespace, command: str) -> list[str]:
    robots = [get_robot(r) for r in args.robots]
    timing = ", ".join(f"{r.name} {r.sim_dt:g} s x {r.decimation}" for r in robots)
    return [
        "# BatchSim throughput vs the raw physics limit",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M UTC}; "
        f"git {git_revision()}",
        f"- machine: {machine()}; Python {platform.python_version()}, mujoco {mujoco.__version__}, "
        f"numpy {np.__version__}",
        f"- policy-steps/s = world policy steps per second (N x policy steps / wall time). One policy "
        f"step = decimation substeps ({timing}), i.e. 50 Hz.",
        f"- physics limit: {REFERENCE.what}; K = {args.limit_steps}.",
        *[f"- {kind.name}: {kind.what}." for kind in args.kinds],
        "- ratio = policy-steps/s / physics limit of the same cell. Randomisation is off in every "
        f"row except the one marked `paper`: `Randomization()` at N={RANDOMIZED_CELL[0]}, "
        f"{RANDOMIZED_CELL[1]} threads (its limit uses the same randomised per-world models).",
        f"- each number: the best of {args.rounds} interleaved rounds of {args.seconds / args.rounds:g} s "
        f"after a warm-up of {args.warmup:g} s per row (BatchSim, its replay of the env's episodes, "
        f"our env rows and the random-target rollout: at least {WARMUP_ROBOT_SECONDS:g} s of robot "
        f"time, so their worlds are in the steady fall-and-reset cycle); flat terrain; seed {args.seed}.",
        "- other load: cores kept busy by *other* processes during the cell (/proc/stat minus this "
        f"process). Each cell waits for other load < {args.quiet_load:g} cores (at most "
        f"{args.quiet_timeout:g} s) and is re-measured up to {args.retries} times while it was "
        "higher, keeping the quietest attempt; on a loaded cell the numbers, the 2-thread ones "
        "most, are depressed.",
        "",
    ]


def table(rows: list[Row]) -> list[str]:
    lines = ["| N | threads | randomisation | measured | policy-steps/s | physics limit | ratio "
             "| other load | notes |",
             "|---:|---:|---|---|---:|---:|---:|---:|---|"]
    for r in rows:
        load = "?" if r.other_load is None else f"{r.other_load:.2f}"
        lines.append(f"| {r.cell.worlds} | {r.cell.threads} | {'paper' if r.cell.randomize else 'off'} "
                     f"| {r.kind} | {r.rate:,.0f} | {r.limit:,.0f} | {r.ratio:.2f} | {load} "
                     f"| {r.notes} |")
    return lines


def front_end_verdicts(rows: list[Row]) -> list[str]:
    """Env front-ends against BatchSim stepping their own episodes (the env's episodes row, or
    the BatchSim row where that was not run), and against the BatchSim row's episodes: TorchRL
    env >= 0.8 at N=64; the PettingZoo env's overhead over one world's BatchSim step <= 30%."""
    by_kind = {(r.cell, r.kind): r for r in rows}
    out = []
    for r in rows:
        if r.kind not in ("TorchRL env", "PettingZoo env") or r.cell.randomize:
            continue
        bare, same = by_kind.get((r.cell, "BatchSim")), baseline_row(r, by_kind)
        if same is None:
            continue
        where = f"N={r.cell.worlds}, {r.cell.threads} thread{'s' * (r.cell.threads > 1)}"
        judged = same.kind == ENV_EPISODES
        against = "in the same episodes" if judged else "in the BatchSim row"
        ratio, other = r.rate / same.rate, (r.rate / bare.rate if bare and bare is not same else None)
        if r.kind == "TorchRL env":
            target = (f" (target >= 0.8 at N=64: {_verdict(ratio >= 0.8, judged)})"
                      if r.cell.worlds == 64 else "")
            also = "" if other is None else f"; {other:.2f} against the BatchSim row"
            out.append(f"- {r.cell.robot}: TorchRL env / BatchSim {against} at {where} = "
                       f"{ratio:.2f}{target}{also}")
        else:
            overhead = 1.0 / ratio - 1.0
            also = "" if other is None else f"; {1.0 / other - 1.0:.0%} over the BatchSim row's"
            out.append(f"- {r.cell.robot}: PettingZoo env at {where}: {overhead:.0%} overhead over "
                       f"BatchSim's step {against} (target <= 30%: "
                       f"{_verdict(overhead <= 0.3, judged)}){also}")
    return out


def baseline_row(row: Row, by_kind: dict) -> Optional[Row]:
    """The measured row that runs ``row``'s physics alone in its cell (``RowKind.physics_of``),
    or the BatchSim row where that one was not run; ``by_kind``: (cell, kind) -> row."""
    physics_of = next((k.physics_of for k in ROW_KINDS if k.name == row.kind), "BatchSim")
    return by_kind.get((row.cell, physics_of)) or by_kind.get((row.cell, "BatchSim"))


def _verdict(met: bool, judged: bool) -> str:
    """A target's verdict, given only where the env's episodes row was the baseline."""
    if not judged:
        return f"not judged without the {ENV_EPISODES!r} row"
    return "met" if met else "NOT met"


def physics_slowdowns(rows: list[Row]) -> list[str]:
    """How much slower BatchSim.step ran in each row than in the row that runs its physics alone
    (``RowKind.physics_of``), in the same cell: for the env and idle-gap rows the part of their
    overhead that is the host's (work between steps evicts the physics from the caches), for the
    env's episodes row the price of the env's episodes over the BatchSim row's."""
    by_kind = {(r.cell, r.kind): r for r in rows}
    out = []
    for r in rows:
        base = baseline_row(r, by_kind)
        if r.kind == "BatchSim" or r.sim_step_us is None or base is None or not base.sim_step_us:
            continue
        c = r.cell
        where = f"N={c.worlds}, {c.threads} thread{'s' * (c.threads > 1)}" + (", paper" * c.randomize)
        change = r.sim_step_us / base.sim_step_us - 1
        out.append(f"- {c.robot}, {where}: BatchSim.step in the {r.kind} row {r.sim_step_us:,.0f} µs, "
                   f"in the {base.kind} row {base.sim_step_us:,.0f} µs ({change:+.0%})")
    return out


def verdicts(rows: list[Row]) -> list[str]:
    """The issue's target, per robot: BatchSim >= 0.9 of the limit at N=64, 2 threads, no DR."""
    out = []
    for r in rows:
        c = r.cell
        if (r.kind == "BatchSim" and c.worlds == TARGET_WORLDS and c.threads == TARGET_THREADS
                and not c.randomize):
            met = "met" if r.ratio >= TARGET_RATIO else "NOT met"
            load = "" if r.other_load is None else f" (other load {r.other_load:.2f} cores)"
            out.append(f"- {c.robot}: BatchSim / limit at N={TARGET_WORLDS}, {TARGET_THREADS} threads "
                       f"= {r.ratio:.2f} -> target >= {TARGET_RATIO} {met}{load}")
    return out


# ------------------------------------------------------------------------------------- main


def cells(robot: str, worlds: list[int], threads: list[int]) -> list[Cell]:
    """The grid, plus the randomised cell where the grid holds its N and thread count."""
    grid = [Cell(robot, n, t, False) for n in worlds for t in threads]
    n, t = RANDOMIZED_CELL
    return grid + ([Cell(robot, n, t, True)] if n in worlds and t in threads else [])


def int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    kinds = {k.name: k for k in ROW_KINDS}
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="all", choices=(*ROBOT_NAMES, "all"))
    p.add_argument("--worlds", type=int_list, default=[1, 16, 64, 256], help="e.g. 1,16,64,256")
    p.add_argument("--threads", type=int_list, default=[1, 2], help="e.g. 1,2")
    p.add_argument("--seconds", type=float, default=1.5, help="timed wall seconds per row and cell")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds the seconds are split in")
    p.add_argument("--warmup", type=float, default=0.3, help="untimed seconds per row before timing")
    p.add_argument("--limit-steps", type=int, default=50,
                   help="K: policy steps per rollout call of the limit (50 = 1 s of robot time)")
    p.add_argument("--kinds", default=",".join(kinds),
                   help=f"comma-separated row kinds besides the limit; any of: {', '.join(kinds)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet-load", type=float, default=0.15,
                   help="before each cell wait until other processes use fewer cores than this")
    p.add_argument("--quiet-timeout", type=float, default=60.0, help="longest such wait, s")
    p.add_argument("--retries", type=int, default=2,
                   help="re-measure a cell this often while other load exceeded --quiet-load")
    p.add_argument("--out", type=results_file, default=DEFAULT_OUT, help="markdown file, overwritten")
    args = p.parse_args(argv)
    args.robots = list(ROBOT_NAMES) if args.robot == "all" else [args.robot]
    try:
        args.kinds = [kinds[name.strip()] for name in args.kinds.split(",") if name.strip()]
    except KeyError as exc:
        p.error(f"unknown row kind {exc}; choose from {', '.join(kinds)}")
    if (args.seconds <= 0 or args.rounds < 1 or args.limit_steps < 1 or args.warmup < 0
            or args.retries < 0 or args.quiet_timeout < 0):
        p.error("--seconds and --limit-steps must be positive, --rounds >= 1, "
                "--warmup, --retries and --quiet-timeout >= 0")
    return args


def run_cell(cell: Cell, args: argparse.Namespace) -> list[Row]:
    """Measure one cell; if other processes loaded the machine meanwhile, try again (up to
    ``--retries`` times) and keep the quietest attempt."""
    best: Optional[list[Row]] = None
    for _ in range(1 + args.retries):
        wait_for_quiet(args.quiet_load, args.quiet_timeout)
        setup = make_setup(cell, args.limit_steps, args.seed)
        load = LoadMeter()
        try:
            kinds = [kind for kind in args.kinds if kind.applies(cell)]
            measured = measure_cell(setup, [REFERENCE, *kinds], args.seconds, args.rounds,
                                    args.warmup)
        finally:
            setup.sim.close()
        other = load.cores()
        limit = measured[REFERENCE.name][0].rate
        rows = [Row(cell, kind.name, measured[kind.name][0].rate, limit, measured[kind.name][1],
                    other, measured[kind.name][2]) for kind in kinds]
        if best is None or (other or 0.0) < (best[0].other_load or 0.0):
            best = rows
        if other is None or other < args.quiet_load:
            break
    return best


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *given])
    lines = header(args, command)
    all_rows: list[Row] = []
    print("\n".join(lines), flush=True)
    for robot in args.robots:
        rows: list[Row] = []
        # only cells some chosen row kind applies to (the PettingZoo rows, say, are N = 1 only)
        grid = [c for c in cells(robot, args.worlds, args.threads) if any(k.applies(c) for k in args.kinds)]
        for i, cell in enumerate(grid, 1):
            new = run_cell(cell, args)
            rows += new
            other = new[0].other_load
            progress = "; ".join(f"{r.kind} {r.rate:,.0f} ({r.ratio:.2f})" for r in new)
            print(f"[{robot} {i}/{len(grid)}] N={cell.worlds} threads={cell.threads} "
                  f"randomisation={'paper' if cell.randomize else 'off'}: limit {new[0].limit:,.0f}; "
                  f"{progress}; other load {'?' if other is None else f'{other:.2f}'} cores",
                  flush=True)
        r = get_robot(robot)
        lines += [f"## {robot} ({r.num_dof} DoF, {r.sim_dt:g} s x {r.decimation})", "", *table(rows), ""]
        all_rows += rows
    summary = verdicts(all_rows) + front_end_verdicts(all_rows)
    if summary:
        lines += ["## Targets", "", *summary, ""]
        print("\n".join(summary))
    slowdowns = physics_slowdowns(all_rows)
    if slowdowns:
        lines += ["## The physics step in each row against its baseline row", "", *slowdowns, ""]
        print("\n".join(slowdowns))
    with atomic_write(args.out) as f:
        f.write("\n".join(lines).encode())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
