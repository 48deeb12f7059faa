"""MAPPO: one clipped-PPO loss per actor on the shared advantage, one centralised critic.

Both groups receive the same (shared) reward and share one centralised critic on the root
``state``, so one GAE over the root reward gives the advantage of every actor; each actor's
``ClipPPOLoss`` then reads its own nested action and log-probability keys (``upper`` and
``lower`` for the dual-level controller, ``whole`` for the single-transformer ablation). The
critic loss is counted once (in the first actor's loss), and one optimiser steps all parameters
together.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE

from .config import PPOConfig
from .policy import ActorCritic


class GroupPPOLoss(LossModule):
    """Sum of the per-actor PPO losses; every output key but the critic's is suffixed with its actor."""

    def __init__(self, policy: ActorCritic, ppo: PPOConfig):
        super().__init__()
        self.losses = torch.nn.ModuleDict()
        for i, (name, actor) in enumerate(policy.actors.items()):
            loss = ClipPPOLoss(
                actor_network=actor, critic_network=policy.critic if i == 0 else None,
                clip_epsilon=ppo.clip_epsilon, entropy_coeff=ppo.entropy_coeff,
                critic_coeff=ppo.critic_coeff if i == 0 else None,
                loss_critic_type="l2", normalize_advantage=True)
            loss.set_keys(action=(name, "action"), sample_log_prob=(name, "action_log_prob"),
                          advantage="advantage", value_target="value_target", value="state_value")
            self.losses[name] = loss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = {}
        for group, loss in self.losses.items():
            for key, value in loss(tensordict).items():
                out[key if key == "loss_critic" or key == "explained_variance" else f"{key}_{group}"] = value
        return TensorDict(out, batch_size=[])

    def critic_loss(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The critic's term alone (for stages that train the actors by other losses)."""
        loss = next(iter(self.losses.values()))
        return loss.loss_critic(tensordict)[0].mean()


def make_gae(policy: ActorCritic, ppo: PPOConfig) -> GAE:
    """GAE on the root reward (the shared reward) with the centralised critic."""
    return GAE(gamma=ppo.gamma, lmbda=ppo.lmbda, value_network=policy.critic, average_gae=False)


def shared_reward(batch: TensorDictBase) -> TensorDictBase:
    """Expose the groups' shared reward at the root, where GAE reads it ([..., 1])."""
    batch.set(("next", "reward"), batch.get(("next", "upper", "reward")).squeeze(-2))
    return batch
