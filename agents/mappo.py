"""MAPPO for the two groups: one clipped-PPO loss per group on the shared advantage, one critic.

Both groups receive the same (shared) reward and share one centralised critic on the root
``state``, so one GAE over the root reward gives the advantage of both; each group's
``ClipPPOLoss`` then reads its own nested action and log-probability keys. The critic loss is
counted once (in the upper group's loss), and one optimiser steps all parameters together.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE

from .config import PPOConfig
from .policy import DualPolicy

GROUPS = ("upper", "lower")


class DualPPOLoss(LossModule):
    """Sum of the per-group PPO losses; every output key is suffixed with its group."""

    def __init__(self, policy: DualPolicy, ppo: PPOConfig):
        super().__init__()
        self.losses = torch.nn.ModuleDict()
        for group in GROUPS:
            loss = ClipPPOLoss(
                actor_network=getattr(policy, group),
                critic_network=policy.critic if group == "upper" else None,
                clip_epsilon=ppo.clip_epsilon, entropy_coeff=ppo.entropy_coeff,
                critic_coeff=ppo.critic_coeff if group == "upper" else None,
                loss_critic_type="l2", normalize_advantage=True)
            loss.set_keys(action=(group, "action"), sample_log_prob=(group, "action_log_prob"),
                          advantage="advantage", value_target="value_target", value="state_value")
            self.losses[group] = loss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = {}
        for group, loss in self.losses.items():
            for key, value in loss(tensordict).items():
                out[key if key == "loss_critic" or key == "explained_variance" else f"{key}_{group}"] = value
        return TensorDict(out, batch_size=[])


def make_gae(policy: DualPolicy, ppo: PPOConfig) -> GAE:
    """GAE on the root reward (the shared reward) with the centralised critic."""
    return GAE(gamma=ppo.gamma, lmbda=ppo.lmbda, value_network=policy.critic, average_gae=False)


def shared_reward(batch: TensorDictBase) -> TensorDictBase:
    """Expose the groups' shared reward at the root, where GAE reads it ([..., 1])."""
    batch.set(("next", "reward"), batch.get(("next", "upper", "reward")).squeeze(-2))
    return batch
