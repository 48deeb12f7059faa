"""Native batched TorchRL env over N worlds with agent groups ``upper`` and ``lower``.

TorchRL's multi-agent key layout: per group ``(group, "observation")`` [N, 1, obs],
``(group, "action")`` [N, 1, act], ``(group, "reward")`` [N, 1, 1] and
``(group, "done" | "terminated" | "truncated")`` [N, 1, 1]; the critic ``state`` [N, state_dim] and
the episode flags [N, 1] at the root; each reward term's weighted value under ``("info", name)``.
Partial resets (``"_reset"``) reset only the flagged worlds. Needs the ``[train]`` extra.
"""

from __future__ import annotations

from typing import Any, Optional

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("jaeger_marl.envs.torchrl_env needs the [train] extra: "
                      "pip install 'jaeger-marl[train]'") from exc

import numpy as np

from jaeger_marl.task import TaskConfig, WbcTask

GROUPS = ("upper", "lower")


class HumanoidWbcTorchEnv(EnvBase):
    """``num_worlds`` humanoids stepped together; ``config`` keys are TaskConfig fields."""

    def __init__(self, robot: str = "h1", mode: str = "root", num_worlds: int = 64, *,
                 device: str | torch.device = "cpu", seed: Optional[int] = None, **config: Any):
        super().__init__(device=device, batch_size=torch.Size([num_worlds]))
        self.task = WbcTask(robot, num_worlds, TaskConfig.from_kwargs(mode=mode, **config), seed=seed)
        r = self.task.robot
        self.groups = {"upper": r.upper_idx, "lower": r.lower_idx}
        self._actions = np.zeros((num_worlds, r.num_dof))
        self._make_specs()

    def _make_specs(self) -> None:
        t, n = self.task, self.num_worlds
        history = {"upper": t.config.upper_history, "lower": t.config.lower_history}
        flag = lambda *shape: Unbounded(shape=(n, *shape), dtype=torch.bool, device=self.device)
        obs, act, rew, done = {}, {}, {}, {}
        for g in GROUPS:
            idx = self.groups[g]
            obs[g] = Composite(observation=Unbounded((n, 1, history[g] * t.obs_dim), device=self.device),
                               shape=(n, 1))
            low = torch.as_tensor(t.action_low[idx]).expand(n, 1, idx.size)
            high = torch.as_tensor(t.action_high[idx]).expand(n, 1, idx.size)
            act[g] = Composite(action=Bounded(low, high, (n, 1, idx.size), device=self.device),
                               shape=(n, 1))
            rew[g] = Composite(reward=Unbounded((n, 1, 1), device=self.device), shape=(n, 1))
            done[g] = Composite(done=flag(1, 1), terminated=flag(1, 1), truncated=flag(1, 1),
                                shape=(n, 1))
        info = Composite({name: Unbounded((n,), device=self.device) for name in self._info_keys()},
                         shape=(n,))
        self.observation_spec = Composite(**obs, state=Unbounded((n, t.state_dim), device=self.device),
                                          info=info, shape=(n,))
        self.action_spec = Composite(**act, shape=(n,))
        self.reward_spec = Composite(**rew, shape=(n,))
        self.done_spec = Composite(**done, done=flag(1), terminated=flag(1), truncated=flag(1), shape=(n,))

    def _info_keys(self) -> list[str]:
        return [*self.task.reward_terms, "episode_return", "episode_length", "diverged"]

    def _info(self) -> dict[str, np.ndarray]:
        """Per world: each reward term's weighted value, and the episode's return and length so far."""
        t = self.task
        return {**t.reward_terms, "episode_return": t.episode_return, "episode_length": t.steps,
                "diverged": t.sim.diverged}

    @property
    def num_worlds(self) -> int:
        return self.task.num_worlds

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        # A copy: the task reuses its buffers, and collectors keep what we return.
        return torch.tensor(array, device=self.device)

    def _output(self, with_reward: bool) -> TensorDictBase:
        t, n = self.task, self.num_worlds
        terminated = self._tensor(t.terminated).unsqueeze(-1)
        truncated = self._tensor(t.truncated).unsqueeze(-1)
        done = terminated | truncated
        out = {"state": self._tensor(t.state),
               "info": {name: self._tensor(v).float() for name, v in self._info().items()},
               "done": done, "terminated": terminated, "truncated": truncated}
        reward = self._tensor(t.reward).float().view(n, 1, 1) if with_reward else None
        windows = {"upper": t.upper_obs, "lower": t.lower_obs}
        for g in GROUPS:
            group = {"observation": self._tensor(windows[g]).unsqueeze(1),
                     "done": done.unsqueeze(1), "terminated": terminated.unsqueeze(1),
                     "truncated": truncated.unsqueeze(1)}
            if with_reward:
                group["reward"] = reward
            out[g] = TensorDict(group, batch_size=(n, 1), device=self.device)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            self.task.reset()
        else:
            self.task.reset(np.flatnonzero(mask.reshape(self.num_worlds, -1).any(-1).cpu().numpy()))
        return self._output(with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        for g in GROUPS:
            action = tensordict.get((g, "action"), None)
            expected = (self.num_worlds, 1, self.groups[g].size)
            if action is None:
                raise ValueError(f"missing ({g!r}, 'action') in the input tensordict")
            if tuple(action.shape) != expected:
                raise ValueError(f"({g!r}, 'action'): expected shape {expected}, got {tuple(action.shape)}")
            values = action.reshape(self.num_worlds, -1).detach().cpu().numpy()
            if not np.isfinite(values).all():
                raise ValueError(f"({g!r}, 'action'): contains NaN or inf")
            self._actions[:, self.groups[g]] = values
        self.task.step(self._actions)
        return self._output(with_reward=True)

    def _set_seed(self, seed: Optional[int]) -> None:
        self.task.seed(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.task.close()
        super().close(raise_if_closed=raise_if_closed)
