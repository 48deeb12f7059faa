"""``humanoid_wbc_v0``: the humanoid as a two-agent PettingZoo ``ParallelEnv`` (one world).

Agents ``upper`` (torso + arms) and ``lower`` (legs) share the per-step observation, the reward and
the episode end. ``lower`` observes a 15-step history, ``upper`` a 3-step one (flattened, oldest
first). ``state()`` is the centralised-critic input. Actions are in [-1, 1] per joint, or in the
joint range with ``action_bounds="joint_range"`` (out-of-range values are clipped); PD target =
default pose + action_scale * action.

>>> from jaeger_marl.envs import humanoid_wbc_v0
>>> env = humanoid_wbc_v0.parallel_env(robot="h1", mode="root")
>>> obs, infos = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from jaeger_marl.held import NUMBER_KINDS
from jaeger_marl.robots.robot import as_slice
from jaeger_marl.task import TaskConfig, WbcTask

from .one_world import OneWorldEnv

AGENTS = ("upper", "lower")
_AGENT_SET = frozenset(AGENTS)


class HumanoidWbcParallelEnv(OneWorldEnv, ParallelEnv):
    metadata = {"render_modes": ["human", "rgb_array"], "name": "humanoid_wbc_v0",
                "is_parallelizable": True, "render_fps": 50}

    def __init__(self, robot: str = "h1", mode: str = "root", render_mode: Optional[str] = None,
                 **config: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        if render_mode == "human":  # here, not in the first step, which would have run by then
            from jaeger_marl.sim.render import require_display

            require_display()
        self.task = WbcTask(robot, 1, TaskConfig.from_kwargs(mode=mode, **config))
        self.render_mode = render_mode
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        r = self.task.robot
        self.joint_names = r.joint_names
        self.groups = {"upper": r.upper_idx, "lower": r.lower_idx}
        self.default_pose = r.default_pose
        self._history = history = {"upper": self.task.config.upper_history,
                                   "lower": self.task.config.lower_history}
        d = self.task.obs_dim
        self.observation_spaces = {
            a: gymnasium.spaces.Box(-np.inf, np.inf, (history[a] * d,), np.float32) for a in AGENTS}
        self.action_spaces = {
            a: gymnasium.spaces.Box(self.task.action_low[self.groups[a]],
                                    self.task.action_high[self.groups[a]], dtype=np.float32)
            for a in AGENTS}
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.task.state_dim,), np.float32)
        self._actions = np.zeros((1, r.num_dof))
        # agent -> (its joints, its action shape); a contiguous joint group is a slice (no gather)
        self._action_layout = {a: (as_slice(self.groups[a]), self.action_spaces[a].shape) for a in AGENTS}
        self._info_keys = (*(f"reward/{name}" for name in self.task.reward_terms), "diverged", "episode_step")

    # The same space object on every call (PettingZoo's API test checks identity).
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    @property
    def model(self):
        """The world's ``mujoco.MjModel`` (with this episode's randomised dynamics)."""
        return self.task.sim.models[0]

    def _observations(self) -> dict[str, np.ndarray]:
        window = self.task.world_window
        return {"upper": window(self._history["upper"], 0), "lower": window(self._history["lower"], 0)}

    def _infos(self) -> dict[str, dict[str, float]]:
        """Each agent's own info dict: the reward terms, whether the world diverged, the step."""
        info = dict(zip(self._info_keys, self.task.world_info(0)))
        return {AGENTS[0]: info, AGENTS[1]: info.copy()}

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        self._begin_reset(seed)
        self.task.reset()
        self.agents = list(AGENTS)
        if self.render_mode == "human":  # the viewer shows the start, as after every step
            self.render()
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        try:
            keys = actions.keys()
        except AttributeError:
            raise ValueError(f"actions: expected a dict {{agent: action}} for {list(AGENTS)}, got "
                             f"{type(actions).__name__}") from None
        if keys != _AGENT_SET:
            unknown = sorted(actions.keys() - _AGENT_SET)
            if unknown:
                raise ValueError(f"actions: unknown agent(s) {unknown}; agents are {list(AGENTS)}")
            missing = [a for a in AGENTS if a not in actions]
            raise ValueError(f"actions: missing action for agent {missing[0]!r}")
        row = self._actions[0]
        for agent, (joints, shape) in self._action_layout.items():
            _put_action(agent, actions[agent], shape, row, joints)
        t = self.task
        try:
            t.step(self._actions)
        except ValueError:  # NaN or inf (the shape is ours); the task changed nothing: name the agent
            bad = [a for a in AGENTS if not np.isfinite(self._actions[0, self.groups[a]]).all()]
            if not bad:  # some other error: let it through as raised
                raise
            raise _not_finite(bad[0]) from None
        reward, term, trunc = t.reward.item(0), t.terminated.item(0), t.truncated.item(0)
        obs, infos = self._observations(), self._infos()
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return (obs, dict.fromkeys(AGENTS, reward), dict.fromkeys(AGENTS, term),
                dict.fromkeys(AGENTS, trunc), infos)

    def check_action(self, agent: str, action: Any) -> None:
        """Raise the ``ValueError`` that ``step`` would raise for ``agent``'s ``action``, if any
        (an AEC turn checks its own action this way, before the parallel step runs)."""
        joints, shape = self._action_layout[agent]
        row = np.zeros(self.task.robot.num_dof)
        _put_action(agent, action, shape, row, joints)
        if not np.isfinite(row[joints]).all():
            raise _not_finite(agent)

    def state(self) -> np.ndarray:
        return self.task.state[0].copy()

    def close(self) -> None:
        self._close_view()
        self.task.close()


def _put_action(agent: str, action: Any, shape: tuple[int, ...], row: np.ndarray, joints) -> None:
    """``row[joints] = action``, or a ValueError naming ``agent``: a wrong shape, or not numbers
    (text too, even where it reads as numbers)."""
    if getattr(action, "shape", None) != shape:  # arrays first: np.shape is slower
        try:
            got = np.shape(action)
        except ValueError:  # a ragged sequence
            got = "a ragged sequence"
        if got != shape:
            raise ValueError(f"actions[{agent!r}]: expected shape {shape}, got {got}")
    try:
        if type(action) is not np.ndarray or action.dtype.kind not in NUMBER_KINDS:  # not the usual array
            if np.asarray(action).dtype.kind not in NUMBER_KINDS:
                raise TypeError
        row[joints] = action
    except (TypeError, ValueError):
        raise ValueError(f"actions[{agent!r}]: not an array of numbers: {action!r:.80}") from None


def _not_finite(agent: str) -> ValueError:
    return ValueError(f"actions[{agent!r}]: contains NaN or inf")


class _CheckedTurns(parallel_to_aec_wrapper):
    """PettingZoo's AEC conversion, each agent's action checked on its own turn. The parallel step
    checks them all after the last turn, when the conversion has stored the earlier ones: a
    rejected action would stay stored and fail every later step until ``reset()``."""

    def step(self, action):
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            self.env.check_action(agent, action)
        super().step(action)


def parallel_env(robot: str = "h1", mode: str = "root", render_mode: Optional[str] = None,
                 **config: Any) -> HumanoidWbcParallelEnv:
    """The two-agent ParallelEnv. ``config`` keys are :class:`jaeger_marl.task.TaskConfig` fields."""
    return HumanoidWbcParallelEnv(robot=robot, mode=mode, render_mode=render_mode, **config)


def raw_env(robot: str = "h1", mode: str = "root", render_mode: Optional[str] = None, **config: Any):
    """The AEC version: PettingZoo's ``parallel_to_aec`` conversion over :func:`parallel_env`,
    each agent's action checked on its own turn."""
    return OrderEnforcingWrapper(_CheckedTurns(parallel_env(robot, mode, render_mode, **config)))


env = raw_env
