"""TorchRL modules for the two groups and the shared critic, wired to the env's nested keys.

The lower actor is recurrent in the Transformer-XL sense: it reads ``"lower_memory"`` and
``"lower_memory_valid"`` and writes their successors under ``"next"``, like TorchRL's
``LSTMModule``; :func:`memory_primer` declares those keys on the env so that every (partial) reset
starts an episode with an empty memory. The PPO update re-runs the actor on the *stored* memory of
each sample (Transformer-XL style), which is why rollout and update give the same distribution
for the same parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from .config import ModelConfig
from .networks import Critic, LowerActor, MLPActor

# Root keys (not inside the "lower" group): TorchRL writes "next" entries of a group only from
# the env, so policy-written successors must live where the env's step does not rebuild them.
MEMORY = "lower_memory"
MEMORY_VALID = "lower_memory_valid"


@dataclass
class DualPolicy:
    """The upper and lower actors (ProbabilisticActors) and the centralised critic."""

    upper: ProbabilisticActor
    lower: ProbabilisticActor
    critic: ValueOperator
    upper_net: MLPActor
    lower_net: LowerActor

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"upper": self.upper, "lower": self.lower, "critic": self.critic}


def _actor(net: torch.nn.Module, group: str, in_keys, extra_out=(), spec=None) -> ProbabilisticActor:
    module = TensorDictModule(net, in_keys=list(in_keys),
                              out_keys=[(group, "loc"), (group, "scale"), *extra_out])
    return ProbabilisticActor(module, in_keys={"loc": (group, "loc"), "scale": (group, "scale")},
                              out_keys=[(group, "action")], distribution_class=IndependentNormal,
                              return_log_prob=True, log_prob_key=(group, "action_log_prob"),
                              spec=spec)


def build_policy(env, model: ModelConfig) -> DualPolicy:
    """Actors sized from ``env`` (a HumanoidWbcTorchEnv, possibly transformed) and ``model``."""
    task = env.base_env.task if hasattr(env, "base_env") else env.task
    lower_net = LowerActor(task.obs_dim, task.robot.lower_idx.size, embed_dim=model.embed_dim,
                           num_heads=model.num_heads, num_blocks=model.num_blocks,
                           memory_length=model.memory_length, gru_bias=model.gru_bias,
                           hidden_size=model.hidden_size, init_std=model.init_std)
    upper_net = MLPActor(task.config.upper_history * task.obs_dim, task.robot.upper_idx.size,
                         list(model.upper_hidden), model.init_std)
    lower = _actor(lower_net, "lower", [("lower", "observation"), MEMORY, MEMORY_VALID],
                   extra_out=[("next", MEMORY), ("next", MEMORY_VALID)])
    upper = _actor(upper_net, "upper", [("upper", "observation")])
    critic = ValueOperator(Critic(task.state_dim, list(model.critic_hidden)), in_keys=["state"])
    return DualPolicy(upper=upper, lower=lower, critic=critic, upper_net=upper_net, lower_net=lower_net)


def memory_primer(env, model: ModelConfig) -> TensorDictPrimer:
    """Declares the lower actor's memory on the env; zeros (invalid) at every reset."""
    n = env.batch_size
    shape = (*n, model.memory_length)
    return TensorDictPrimer(
        Composite({MEMORY: Unbounded((*shape, model.num_blocks, model.embed_dim)),
                   MEMORY_VALID: Unbounded(shape, dtype=torch.bool)}, shape=n),
        reset_key="_reset", expand_specs=False)
