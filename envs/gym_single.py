"""Gymnasium single-agent view: one action vector for the whole body (both agents' joints).

For single-agent baselines (rsl_rl PPO, a whole-body transformer). The action is in the robot's
joint order; the observation is the ``lower`` agent's history window (15 steps by default), and
``info["state"]`` carries the critic state for asymmetric actor-critic.

Importing this module registers the view with Gymnasium as ``jaeger_marl/HumanoidWbc-v0``, so
``gymnasium.make("jaeger_marl.envs.gym_single:jaeger_marl/HumanoidWbc-v0", robot="h1_2")`` works
with no import of ours. No TimeLimit wrapper: the task truncates its own episodes.
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium
import numpy as np

from jaeger_marl.held import kernel_input
from jaeger_marl.task import TaskConfig, WbcTask

from .one_world import OneWorldEnv

GYMNASIUM_ID = "jaeger_marl/HumanoidWbc-v0"


class HumanoidWbcGymEnv(OneWorldEnv, gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, robot: str = "h1", mode: str = "root", render_mode: Optional[str] = None,
                 **config: Any):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.task = WbcTask(robot, 1, TaskConfig.from_kwargs(mode=mode, **config))
        self.render_mode = render_mode
        t = self.task
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (t.config.lower_history * t.obs_dim,), np.float32)
        self.action_space = gymnasium.spaces.Box(t.action_low, t.action_high, dtype=np.float32)
        self.joint_names = t.robot.joint_names
        self._info_keys = (*(f"reward/{name}" for name in t.reward_terms), "diverged", "episode_step")

    def _info(self) -> dict:
        t = self.task
        info = dict(zip(self._info_keys, t.world_info(0)))
        info["state"] = t.state[0].copy()
        return info

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=self._begin_reset(seed))  # Gymnasium's own check takes Python ints only
        self.task.reset()
        return self.task.world_window(self.task.config.lower_history, 0), self._info()

    def step(self, action):
        action = kernel_input(action, self.action_space.shape, "action")
        t = self.task
        try:
            t.step(action[None])
        except ValueError:  # NaN or inf (the shape is checked above); the task changed nothing
            if np.isfinite(action).all():  # some other error: let it through as raised
                raise
            raise ValueError("action: contains NaN or inf") from None
        return (t.world_window(t.config.lower_history, 0), float(t.reward[0]), bool(t.terminated[0]),
                bool(t.truncated[0]), self._info())

    def close(self) -> None:
        self._close_view()
        self.task.close()


gymnasium.register(id=GYMNASIUM_ID, entry_point=f"{__name__}:HumanoidWbcGymEnv")
