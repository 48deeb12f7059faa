"""The external single-agent baseline: rsl_rl's PPO (rsl-rl-lib, the trainer of unitree_rl_gym
and legged_gym) on the Gymnasium view of the task, batched over the run's worlds.

The Gymnasium view's contract (:mod:`jaeger_marl.envs.gym_single`): the observation is the
15-step history window, the action one vector for the whole body in the robot's joint order.
rsl_rl needs a vectorised env, so :class:`RslRlVecEnv` serves that contract for N worlds of one
:class:`WbcTask` (the same task, rewards and randomisation as the MAPPO recipes) and gives the
critic the same privileged ``state``. PPO is set up as the MAPPO recipes' is: the run's
hyperparameters (``cfg.ppo``, a fixed learning rate), rewards divided by the running std of the
return (:class:`~.hooks.ReturnScale`, here as they arrive), an unclipped value loss and advantages
normalised per minibatch; the same number of frames (whole batches, as TorchRL's collector
counts them). rsl_rl's own logs therefore show scaled rewards. A comparison at equal frames pits
one MLP for the whole body against JAEGER's two agents, but rsl_rl's PPO also differs in its
gradient clipping (actor and critic each), its networks' initialisation, its time-out bootstrap
and the missing curriculum (docs/training.md lists them). Needs ``pip install rsl-rl-lib``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential

from jaeger_marl import MissingExtra, TrainingDiverged
from jaeger_marl.atomic import atomic_write

from .checkpoint import first_non_finite, refuse_non_finite
from .config import TrainConfig, check
from .hooks import ReturnScale
from .policy import SplitAction
from .threads import torch_threads
from .trainer import make_task

try:
    from rsl_rl.env import VecEnv
    from rsl_rl.runners import OnPolicyRunner
except ImportError as exc:  # pragma: no cover - exercised only without the package
    raise MissingExtra("the rsl_rl recipe needs rsl-rl-lib: pip install 'jaeger-marl[baselines]'") from exc


class RslRlVecEnv(VecEnv):
    """N worlds of the task as rsl_rl's ``VecEnv``: groups ``policy`` (the history window) and
    ``critic`` (the privileged state); finished worlds restart inside ``step``."""

    def __init__(self, cfg: TrainConfig):
        check(cfg)
        self.task = make_task(cfg, cfg.run.num_worlds)
        self.num_envs = self.task.num_worlds
        self.num_actions = self.task.robot.num_dof
        self.max_episode_length = self.task.max_steps
        self.device = cfg.run.device
        self.cfg = {"task": self.task.config.to_dict()}
        self.return_scale = ReturnScale(cfg.ppo.gamma, self.num_envs)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return torch.as_tensor(self.task.steps)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.task.steps[:] = value.cpu().numpy()

    def get_observations(self) -> TensorDict:
        t = self.task
        return TensorDict({"policy": torch.tensor(t.lower_obs), "critic": torch.tensor(t.state)},
                          batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor):
        t = self.task
        t.step(actions.detach().cpu().double().numpy())
        dones = torch.tensor(t.terminated | t.truncated)
        rewards = self.return_scale.scale_step(torch.tensor(t.reward, dtype=torch.float32), dones)
        extras = {"time_outs": torch.tensor(t.truncated),
                  "log": {f"/reward/{k}": float(v.mean()) for k, v in t.reward_terms.items()}}
        finished = np.flatnonzero(dones.numpy())
        if finished.size:
            t.reset(finished)
        return self.get_observations(), rewards, dones, extras

    def close(self) -> None:
        self.task.close()


def train_config(cfg: TrainConfig) -> dict:
    """rsl_rl's runner configuration from ours: same PPO numbers, MLPs of the critic's widths."""
    ppo, hidden = cfg.ppo, list(cfg.model.critic_hidden)
    return {
        "num_steps_per_env": ppo.frames_per_batch // cfg.run.num_worlds,
        "save_interval": 10**9,  # the final model only
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": ppo.num_epochs,
                      "num_mini_batches": ppo.num_minibatches, "clip_param": ppo.clip_epsilon,
                      "gamma": ppo.gamma, "lam": ppo.lmbda, "value_loss_coef": ppo.critic_coeff,
                      "entropy_coef": ppo.entropy_coeff, "learning_rate": ppo.lr,
                      "max_grad_norm": ppo.max_grad_norm, "schedule": "fixed",
                      "use_clipped_value_loss": False, "normalize_advantage_per_mini_batch": True},
        "actor": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu",
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": cfg.model.init_std}},
        "critic": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu"},
        "multi_gpu": None,
    }


def as_actor(policy: torch.nn.Module, robot) -> TensorDictSequential:
    """rsl_rl's deterministic policy on the TorchRL env's keys, so ``evaluate`` runs it unchanged."""
    whole = TensorDictModule(policy, in_keys=[("lower", "observation")], out_keys=[("whole", "action")])
    split = TensorDictModule(SplitAction(robot.upper_idx, robot.lower_idx), in_keys=[("whole", "action")],
                             out_keys=[("upper", "action"), ("lower", "action")])
    return TensorDictSequential(whole, split)


def make_runner(cfg: TrainConfig, env: RslRlVecEnv, run_dir: Path) -> OnPolicyRunner:
    """rsl_rl's runner on ``env``, its networks drawn from ``cfg.run.seed``. It writes nothing
    until it learns (its logs go to ``run_dir/rsl_rl``), so a caller builds it, and the env, before
    writing the run directory: a start that fails leaves none."""
    torch.manual_seed(cfg.run.seed)
    with torch_threads(cfg.run.torch_threads):
        return OnPolicyRunner(env, train_config(cfg), log_dir=str(run_dir / "rsl_rl"), device=cfg.run.device)


def train(cfg: TrainConfig, runner: OnPolicyRunner, run_dir: Path) -> Path:
    """Learn for ``cfg.run.total_frames`` frames; writes ``run_dir/policy.pt`` (TorchScript).
    rsl_rl's runner takes no hooks, so divergence is caught once, before the policy is saved (its
    own ``rsl_rl/model_*.pt`` files are written by the runner as it goes)."""
    iterations = -(-cfg.run.total_frames // cfg.ppo.frames_per_batch)  # whole batches, as TorchRL's
    with torch_threads(cfg.run.torch_threads):
        runner.learn(iterations)
    policy = runner.alg.get_policy()
    key = first_non_finite(policy)
    if key is not None:
        raise TrainingDiverged(f"training diverged: rsl_rl's updates left non-finite values in the policy "
                               f"({key}); no policy.pt was written. Start a new run with a lower ppo.lr "
                               "or ppo.max_grad_norm")
    path = run_dir / "policy.pt"
    with atomic_write(path) as f:
        torch.jit.save(torch.jit.script(policy.as_jit().cpu()), f)
    return path


def load_actor(run_dir: Path, robot, device: str = "cpu") -> TensorDictSequential:
    path = run_dir / "policy.pt"
    policy = torch.jit.load(str(path), map_location=device)
    refuse_non_finite(policy, f"{path}: the policy's weights")
    return as_actor(policy, robot)
