"""TorchRL modules for the actors and the shared critic, wired to the env's nested keys.

Two architectures (``model.architecture``):

- ``dual`` (JAEGER): an MLP actor for the ``upper`` group and a Gated Transformer-XL actor for the
  ``lower`` group, each with its own Gaussian and its own PPO loss;
- ``single`` (the paper's "JAEGER single" ablation): one transformer for the whole body, one
  Gaussian over every joint, whose sampled action is split into the two groups' action keys; the
  dimensions the env holds (the upper body in the curriculum's base stage) are left out of its
  log-probability and entropy (:mod:`.held_dims`).

The transformer is recurrent in the Transformer-XL sense: it reads ``"lower_memory"`` and
``"lower_memory_valid"`` and writes their successors under ``"next"``, like TorchRL's
``LSTMModule``; :func:`memory_specs` declares those keys on the env (a ``PrimedEnv``) so that
every (partial) reset starts an episode with an empty memory. The PPO update re-runs the actor on
the *stored* memory of each sample (Transformer-XL style), which is why rollout and update give
the same distribution for the same parameters.

A *companion* (:meth:`ActorCritic.frozen_copy`) is a frozen copy of the actors that runs beside
them during collection and stores its Gaussians under a prefix (``("base", "lower", "loc")``):
the base policy of the supervised initialisation and the teachers of distillation. It keeps its
own transformer memory (``"<prefix>_memory"``), because a Transformer-XL memory holds one
network's own block inputs and cannot be shared between networks.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Composite, Unbounded
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

from .config import ModelConfig
from .deploy import PolicyStep
from .held_dims import HeldDims, HeldDimsNormal
from .networks import Critic, LowerActor, MLPActor

GROUPS = ("upper", "lower")
ARCHITECTURES = ("dual", "single")


def memory_keys(owner: str = "") -> tuple[str, str]:
    """The memory keys of the acting policy (``owner=""``) or of a companion. Root keys (not
    inside a group): TorchRL writes a group's "next" entries only from the env, so
    policy-written successors must live where the env's step does not rebuild them."""
    name = owner or "lower"
    return f"{name}_memory", f"{name}_memory_valid"


MEMORY, MEMORY_VALID = memory_keys()


class SplitAction(torch.nn.Module):
    """The whole-body action [*, ndof] -> the groups' actions (robot joint indices per group)."""

    def __init__(self, upper_idx: np.ndarray, lower_idx: np.ndarray):
        super().__init__()
        self.register_buffer("upper_idx", torch.as_tensor(upper_idx), persistent=False)
        self.register_buffer("lower_idx", torch.as_tensor(lower_idx), persistent=False)

    def forward(self, action: torch.Tensor):
        return action[..., self.upper_idx], action[..., self.lower_idx]


def _observation_key(net_name: str) -> tuple[str, str]:
    # The upper MLP reads the 3-step window; transformers read the lower window's newest step.
    return ("upper", "observation") if net_name == "upper" else ("lower", "observation")


def _gaussian_module(net_name: str, net: torch.nn.Module, out: tuple, owner: str = "") -> TensorDictModule:
    """``net`` reading its observation (and memory) and writing ``(*out, "loc" | "scale")``."""
    loc_scale = [(*out, "loc"), (*out, "scale")]
    if isinstance(net, LowerActor):
        mem = list(memory_keys(owner))
        return TensorDictModule(net, in_keys=[_observation_key(net_name), *mem],
                                out_keys=[*loc_scale, *(("next", k) for k in mem)])
    return TensorDictModule(net, in_keys=[_observation_key(net_name)], out_keys=loc_scale)


@dataclass
class ActorCritic:
    """The actors (one ProbabilisticActor, and one PPO loss, per entry) and the centralised critic."""

    architecture: str
    actors: dict[str, ProbabilisticActor]  # dual: "upper", "lower"; single: "whole"
    critic: ValueOperator
    nets: dict[str, torch.nn.Module]  # the plain torch networks behind the actors
    groups: dict[str, np.ndarray]  # robot joint indices of each env group
    model: ModelConfig
    action_bounds: tuple[np.ndarray, np.ndarray]  # the env's (low, high) per joint, robot order
    held_dims: Optional[HeldDims] = None  # single: the dims its Gaussian leaves out (curriculum)

    @property
    def acting(self) -> TensorDictSequential:
        """What a collector runs: env tensordict -> both groups' actions."""
        modules = list(self.actors.values())
        if self.architecture == "single":
            modules.append(TensorDictModule(SplitAction(self.groups["upper"], self.groups["lower"]),
                                            in_keys=[("whole", "action")],
                                            out_keys=[("upper", "action"), ("lower", "action")]))
        return TensorDictSequential(*modules)

    def modules(self) -> dict[str, torch.nn.Module]:
        return {**self.actors, "critic": self.critic}

    @property
    def transformer(self) -> str:
        """The name of the transformer actor: the lower body's, or the whole body's."""
        return "whole" if self.architecture == "single" else "lower"

    def gaussian(self, td: TensorDictBase, group: str, prefix: str = "") -> tuple[torch.Tensor, torch.Tensor]:
        """(loc, scale) of ``group``'s actions: recomputed by the live actor on ``td`` (with
        gradients), or, with ``prefix``, the ones a companion stored in ``td`` during collection."""
        name = "whole" if self.architecture == "single" else group
        if prefix:
            loc, scale = td.get((prefix, name, "loc")), td.get((prefix, name, "scale"))
        else:
            dist = self.actors[name].get_dist(td)
            loc, scale = dist.base_dist.loc, dist.base_dist.scale
        if name == "whole":
            idx = torch.as_tensor(self.groups[group], device=loc.device)
            loc, scale = loc[..., idx], scale[..., idx]
        return loc, scale

    def policy_step(self) -> PolicyStep:
        """The deterministic acting step as one plain torch module (what deployment runs)."""
        if self.architecture == "single":
            return PolicyStep(self.nets["whole"], self.action_bounds)
        return PolicyStep(self.nets["lower"], self.action_bounds, self.nets["upper"], self.groups["upper"],
                          self.groups["lower"])

    def frozen_copy(self, prefix: str, names: tuple[str, ...] | None = None) -> Companion:
        """A companion: frozen copies of the actor networks ``names`` (default all) writing
        ``(prefix, name, "loc")`` and ``(prefix, name, "scale")``."""
        modules = []
        for name, net in self.nets.items():
            if names is not None and name not in names:
                continue
            frozen = copy.deepcopy(net).requires_grad_(False)
            modules.append(_gaussian_module(name, frozen, (prefix, name), owner=prefix))
        return Companion(*modules)


class Companion(TensorDictSequential):
    """Frozen actors beside the acting policy (:meth:`ActorCritic.frozen_copy`) that run only
    while ``awake``. Asleep (the base policy outside the curriculum's ``init`` stage, where nothing
    reads it) it writes NaN Gaussians, so a collector's batch keeps one set of keys and a read of
    them is loud, and leaves its memory to the env, which carries it unchanged. Its transformer
    step costs about as much as the acting policy's own."""

    def __init__(self, *modules: TensorDictModule):
        super().__init__(*modules)
        self.awake = True

    def forward(self, tensordict: TensorDictBase, tensordict_out=None, **kwargs) -> TensorDictBase:
        if self.awake:
            return super().forward(tensordict, tensordict_out, **kwargs)
        for module in self.module:
            observation = tensordict.get(module.in_keys[0])
            actions = module.module.head.log_std.numel()
            nan = torch.full((*observation.shape[:-1], actions), float("nan"), device=observation.device)
            for key in module.out_keys[:2]:  # loc, scale
                tensordict.set(key, nan)
        return tensordict


def build_policy(env, model: ModelConfig) -> ActorCritic:
    """Actors sized from ``env`` (a HumanoidWbcTorchEnv, possibly transformed) and ``model``."""
    if model.architecture not in ARCHITECTURES:
        raise ValueError(f"model.architecture must be one of {ARCHITECTURES}, got {model.architecture!r}")
    task = env.base_env.task if hasattr(env, "base_env") else env.task
    robot = task.robot

    def transformer(action_dim: int) -> LowerActor:
        return LowerActor(task.obs_dim, action_dim, embed_dim=model.embed_dim, num_heads=model.num_heads,
                          num_blocks=model.num_blocks, memory_length=model.memory_length,
                          gru_bias=model.gru_bias, hidden_size=model.hidden_size, init_std=model.init_std)

    if model.architecture == "dual":
        nets = {"upper": MLPActor(task.config.upper_history * task.obs_dim, robot.upper_idx.size,
                                  list(model.upper_hidden), model.init_std),
                "lower": transformer(robot.lower_idx.size)}
    else:
        nets = {"whole": transformer(robot.num_dof)}
    held = HeldDims(robot.num_dof) if model.architecture == "single" else None
    actors = {}
    for name, net in nets.items():
        actors[name] = ProbabilisticActor(
            _gaussian_module(name, net, (name,)), in_keys={"loc": (name, "loc"), "scale": (name, "scale")},
            out_keys=[(name, "action")], return_log_prob=True, log_prob_key=(name, "action_log_prob"),
            **({"distribution_class": IndependentNormal} if held is None else
               {"distribution_class": HeldDimsNormal, "distribution_kwargs": {"held": held}}))
    critic = ValueOperator(Critic(task.state_dim, list(model.critic_hidden)), in_keys=["state"])
    return ActorCritic(model.architecture, actors, critic, nets,
                       {"upper": robot.upper_idx, "lower": robot.lower_idx}, model,
                       (task.action_low, task.action_high), held)


def memory_specs(env, models: dict[str, ModelConfig]) -> Composite:
    """The transformer memories to declare on the env (:class:`PrimedEnv`), zero (invalid) at
    every reset: one per owner (``""`` = the acting policy, else a companion's prefix) with that
    owner's sizes."""
    n = env.batch_size
    specs = {}
    for owner, model in models.items():
        memory, valid = memory_keys(owner)
        shape = (*n, model.memory_length)
        specs[memory] = Unbounded((*shape, model.num_blocks, model.embed_dim))
        specs[valid] = Unbounded(shape, dtype=torch.bool)
    return Composite(specs, shape=n)
