"""Trainer hooks: every piece of the PPO recipe that is not the loss lives here, registered on
``torchrl.trainers.Trainer`` stages, so later stages (curriculum, distillation) add hooks instead
of editing the loop. A hook with state implements ``state_dict``/``load_state_dict`` and is
saved in checkpoints."""

from __future__ import annotations

import os
import time

import torch
from tensordict import TensorDictBase
from torchrl.trainers import TrainerHookBase

from jaeger_marl import TrainingDiverged

from .checkpoint import first_non_finite
from .mappo import shared_reward


class StatelessHook(TrainerHookBase):
    """A hook with nothing to checkpoint."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        pass


class FiniteGuard(StatelessHook):
    """``post_steps``, registered before every hook that saves: stops the run as soon as an update
    leaves a NaN or inf parameter, so nothing saved ever holds one and the next collection does
    not fail on NaN actions far from the cause. ``remedy`` ends the message: what to change, in
    the settings of the run that registers it."""

    def __init__(self, modules: dict[str, torch.nn.Module], remedy: str):
        self.modules = modules
        self.remedy = remedy
        self.trainer = None

    def __call__(self) -> None:
        for name, module in self.modules.items():
            key = first_non_finite(module)
            if key is not None:
                raise TrainingDiverged(
                    f"training diverged at {self.trainer.collected_frames:,} frames: the update left "
                    f"non-finite values in {name} ({key}); nothing non-finite was saved. {self.remedy}")

    def register(self, trainer, name: str = "finite_guard"):
        self.trainer = trainer
        trainer.register_op("post_steps", self)


class TorchThreads(StatelessHook):
    """Torch on ``collect`` threads while the env steps and on ``update`` threads (0 = every
    usable core) for the PPO update: during collection torch's spinning OpenMP workers would
    compete with MuJoCo's pool, while during the update the physics is idle and its cores are free.
    Only while the trainer trains: its shutdown, which runs however training ends, gives the
    process back the count it had."""

    def __init__(self, collect: int, update: int):
        if collect < 1:
            raise ValueError(f"run.torch_threads must be >= 1, got {collect}")
        if update < 0:
            raise ValueError(f"run.update_threads must be >= 0 (0 = every usable core), got {update}")
        self.collect = collect
        self.update = update or len(os.sched_getaffinity(0))

    def start(self) -> None:
        self.previous = torch.get_num_threads()
        self.for_collection()

    def for_update(self) -> None:
        torch.set_num_threads(self.update)

    def for_collection(self) -> None:
        torch.set_num_threads(self.collect)

    def restore(self) -> None:
        torch.set_num_threads(self.previous)

    def register(self, trainer, name: str = "torch_threads"):
        trainer.register_op("setup", self.start)
        trainer.register_op("pre_optim_steps", self.for_update)
        trainer.register_op("post_steps", self.for_collection)
        trainer.register_op("shutdown", self.restore)


class AdvantageHook(StatelessHook):
    """``batch_process``: shared reward at the root, scaled by a :class:`ReturnScale`, then GAE
    once per collected batch."""

    def __init__(self, gae, scale: "ReturnScale"):
        self.gae, self.scale = gae, scale

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        batch = shared_reward(batch)
        batch.set(("next", "reward"), self.scale(batch))
        with torch.no_grad():
            self.gae(batch)
        return batch

    def register(self, trainer, name: str = "advantage"):
        trainer.register_op("batch_process", self)


class ReturnScale(TrainerHookBase):
    """Divides rewards by the running std of the discounted return (as gymnasium's
    NormalizeReward), so value targets stay O(1) whatever the reward weights: the paper's
    penalties make raw returns O(100-1000), whose critic gradients would swamp the actors' under a
    shared gradient-norm clip. Logged returns stay unscaled (they come from the env's info)."""

    def __init__(self, gamma: float, num_worlds: int, epsilon: float = 1e-8):
        self.gamma, self.epsilon = gamma, epsilon
        self.running = torch.zeros(num_worlds)
        self.count, self.mean, self.var = 0, 0.0, 1.0

    def __call__(self, batch: TensorDictBase) -> torch.Tensor:
        """A collected batch's rewards [N, T, 1], scaled by the statistics that include them."""
        reward = batch.get(("next", "reward"))
        done = batch.get(("next", "done"))
        returns = torch.stack([self._accumulate(reward[:, t, 0], done[:, t, 0])
                               for t in range(reward.shape[1])], dim=1)
        self._update(returns.reshape(-1).double())
        return reward / (self.var ** 0.5 + self.epsilon)

    def scale_step(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """One step's rewards [N], scaled as they arrive (gymnasium's NormalizeReward), for a
        trainer that takes its rewards from the env, as rsl_rl does."""
        self._update(self._accumulate(reward, done).double())
        return reward / (self.var ** 0.5 + self.epsilon)

    def _accumulate(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """Every world's discounted return after this step's rewards [N], restarted where it ended."""
        self.running = self.running.to(reward.device) * self.gamma + reward
        returns = self.running
        self.running = self.running * ~done
        return returns

    def _update(self, x: torch.Tensor) -> None:
        """Chan et al.'s parallel update of the running mean and variance."""
        n, mean, var = x.numel(), x.mean().item(), x.var(unbiased=False).item()
        total = self.count + n
        delta = mean - self.mean
        m2 = self.var * self.count + var * n + delta ** 2 * self.count * n / total
        self.count, self.mean, self.var = total, self.mean + delta * n / total, m2 / total

    def register(self, trainer, name: str = "return_scale"):
        pass  # called by AdvantageHook, which owns the order of operations

    def state_dict(self) -> dict:
        return {"running": self.running.cpu().clone(), "count": self.count, "mean": self.mean,
                "var": self.var}

    def load_state_dict(self, state_dict: dict) -> None:
        self.running = state_dict["running"].clone()
        self.count, self.mean, self.var = state_dict["count"], state_dict["mean"], state_dict["var"]


class MinibatchIterator(TrainerHookBase):
    """``pre_epoch`` shuffles the flattened batch; ``process_optim_batch`` hands out the next slice.

    Its own seeded generator keeps minibatch order reproducible and restorable from a checkpoint.
    """

    def __init__(self, num_minibatches: int, seed: int):
        self.num_minibatches = num_minibatches
        self.generator = torch.Generator().manual_seed(seed)
        self._chunks: list[TensorDictBase] = []

    def shuffle(self, batch: TensorDictBase) -> TensorDictBase:
        # The losses read only the root entries once GAE has run: leaving "next" (the successor
        # observations and transformer memories) out halves what every shuffle copies.
        flat = batch.exclude("next").reshape(-1)
        order = torch.randperm(flat.numel(), generator=self.generator)
        self._chunks = list(flat[order].chunk(self.num_minibatches))
        return batch

    def next_minibatch(self, batch: TensorDictBase) -> TensorDictBase | None:
        return self._chunks.pop(0) if self._chunks else None

    def register(self, trainer, name: str = "minibatches"):
        trainer.register_op("pre_epoch", self.shuffle)
        trainer.register_op("process_optim_batch", self.next_minibatch)

    def state_dict(self):
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state_dict):
        self.generator.set_state(state_dict["generator"])


class TrainingStats(StatelessHook):
    """``pre_steps_log``: finished episodes' return and length, each reward term, frames/s."""

    PROGRESS_KEYS = ("episode_return", "episode_length", "fps")

    def __init__(self, reward_term_names: tuple[str, ...]):
        self.reward_term_names = reward_term_names  # the columns of ("info", "reward_terms")
        self._last_time = None
        self._progress: dict = {}

    def __call__(self, batch: TensorDictBase) -> dict:
        now = time.perf_counter()
        stats = {}
        if self._last_time is not None:
            stats["fps"] = batch.numel() / (now - self._last_time)
        self._last_time = now
        done = batch.get(("next", "done")).squeeze(-1)
        info = batch.get(("next", "info"))
        if done.any():
            stats["episode_return"] = info["episode_return"][done].mean().item()
            stats["episode_length"] = info["episode_length"][done].mean().item()
        # the env's shared reward (each group holds it); the root one is scaled for the critic
        stats["reward_per_step"] = batch.get(("next", "upper", "reward")).mean().item()
        term_means = info["reward_terms"].reshape(-1, len(self.reward_term_names)).mean(0).tolist()
        stats.update({f"reward/{name}": value for name, value in zip(self.reward_term_names, term_means)})
        stats["diverged"] = info["diverged"].mean().item()
        stats["done_fraction"] = done.float().mean().item()
        self._progress = {k: round(stats[k], 1) for k in self.PROGRESS_KEYS if k in stats}
        return stats

    def progress(self, batch: TensorDictBase) -> dict:
        """The few numbers shown on the progress bar (the trainer logs them only once)."""
        return {**self._progress, "log_pbar": True}

    def register(self, trainer, name: str = "training_stats"):
        trainer.register_op("pre_steps_log", self)
        trainer.register_op("pre_steps_log", self.progress)
