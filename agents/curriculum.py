"""JAEGER's curriculum (paper section 3.3) as TorchRL trainer hooks.

Three stages, any ordered subset of them per recipe:

========  ==========================================  =================================  =========
stage     what is optimised                           task knobs                         base
========  ==========================================  =================================  =========
``base``  PPO on the lower body's actor, the critic   upper body held at default pose    --
``init``  MSE of the upper actor's mean to the        reference amplitude                frozen
          reference joints; KL(lower || base); the    ``init_amplitude`` (0.5)           copy of
          critic (so RL starts with a fitted value)                                      the lower
``rl``    PPO on every actor, the critic              full amplitude                     --
========  ==========================================  =================================  =========

:class:`Curriculum` (``post_steps``) owns the stage: it moves on when a stage's frame budget is
spent (or, for ``base``, when episodes last long enough), sets the task's knobs, snapshots the
base policy into the ``base`` companion when ``init`` begins, and tells the
:class:`StageStepper` (the run's ``OptimizationStepper``) which loss terms to optimise. The stage
is logged and checkpointed, so a resumed run continues in its stage.

The base policy's action distribution is recorded *during collection* by a frozen companion with
its own transformer memory (see :mod:`.policy`), and read back by :class:`BaseKL` at update time.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import DefaultOptimizationStepper, TrainerHookBase

from ..task.config import TaskConfig, check_amplitude_scale
from .config import CurriculumConfig
from .policy import ActorCritic, memory_keys

STAGES = ("base", "init", "rl")
BASE = "base"  # the companion prefix of the frozen base policy


def check_stages(stages: tuple[str, ...]) -> None:
    if not stages or any(s not in STAGES for s in stages) or len(set(stages)) != len(stages):
        raise ValueError(f"curriculum.stages must be distinct names from {STAGES}, got {list(stages)}")
    if list(stages) != sorted(stages, key=STAGES.index):
        raise ValueError(f"curriculum.stages must keep the order {STAGES}, got {list(stages)}")
    if "init" in stages and "base" not in stages:
        raise ValueError("curriculum stage 'init' regularises towards the base policy: it needs 'base' first")


def check_curriculum(cfg: CurriculumConfig, task: Mapping[str, Any]) -> None:
    """Raise, naming the setting, if a curriculum config cannot run on a task with the
    overrides ``task`` (a run's ``cfg.task``)."""
    check_stages(tuple(cfg.stages))
    if "hold_upper_default" in task:  # the curriculum sets it in every stage: training would ignore it
        raise ValueError("task.hold_upper_default is the curriculum's knob (the upper body is held in "
                         "its base stage and released after): leave it out of the run's config")
    episode_length_s = TaskConfig.from_kwargs(**task).episode_length_s
    if not 0 <= cfg.base_until_episode_s <= episode_length_s:
        # finished episodes last at most the episode length: a longer goal would never be reached
        raise ValueError(f"curriculum.base_until_episode_s must be in [0, task.episode_length_s = "
                         f"{episode_length_s:g}] (0: off), got {cfg.base_until_episode_s}")
    if not (0 <= cfg.base_fraction <= 1 and 0 <= cfg.init_fraction <= 1
            and cfg.base_fraction + cfg.init_fraction <= 1):
        raise ValueError("curriculum.base_fraction and init_fraction must be in [0, 1] and sum to "
                         f"at most 1, got {cfg.base_fraction} and {cfg.init_fraction}")
    for stage in ("base", "init"):  # a stage's end is checked after each batch: it runs at least one
        if stage in cfg.stages[:-1] and getattr(cfg, f"{stage}_fraction") == 0:
            raise ValueError(f"curriculum.{stage}_fraction is 0 while {stage!r} is listed in curriculum.stages: "
                             f"a listed stage runs at least one batch; leave {stage!r} out of the stages instead")
    try:  # read when init begins, after the whole base budget: checked now
        check_amplitude_scale(cfg.init_amplitude)
    except ValueError as exc:
        raise ValueError(f"curriculum.init_amplitude: {exc}") from None
    for name in ("mse_coeff", "kl_coeff"):
        if not getattr(cfg, name) >= 0:
            raise ValueError(f"curriculum.{name} must be >= 0, got {getattr(cfg, name)}")


def needs_base_companion(cfg: CurriculumConfig) -> bool:
    return "init" in cfg.stages


class UpperImitation:
    """L_SL: mean squared error between the upper actor's mean action and the reference joints
    (the newest step of the upper observation), both in action units, clipped to the bounds."""

    def __init__(self, policy: ActorCritic, task, coeff: float):
        self.policy, self.coeff = policy, coeff
        up = task.robot.upper_idx
        self.obs_dim, self.ref = task.obs_dim, task.reference_slice
        self.up = torch.as_tensor(up)
        self.default = torch.as_tensor(task.robot.default_pose[up], dtype=torch.float32)
        self.scale = float(task.robot.action_scale)
        self.low = torch.as_tensor(task.action_low[up])
        self.high = torch.as_tensor(task.action_high[up])

    def target(self, td: TensorDictBase) -> torch.Tensor:
        newest = td.get(("upper", "observation"))[..., -self.obs_dim:]
        device = newest.device
        reference = newest[..., self.ref][..., self.up.to(device)]
        return torch.clamp((reference - self.default.to(device)) / self.scale, self.low.to(device),
                           self.high.to(device))

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        loc, _ = self.policy.gaussian(td, "upper")
        return self.coeff * (loc - self.target(td)).pow(2).mean()


def gaussian_kl(loc, scale, loc_ref, scale_ref) -> torch.Tensor:
    """KL(N(loc, scale) || N(loc_ref, scale_ref)) of diagonal Gaussians, summed over the last dim."""
    var, var_ref = scale.pow(2), scale_ref.pow(2)
    return (torch.log(scale_ref / scale) + (var + (loc - loc_ref).pow(2)) / (2 * var_ref) - 0.5).sum(-1)


class BaseKL:
    """L_KL: KL(pi_lower || pi_base) on the collected states, pi_base as the companion recorded it."""

    def __init__(self, policy: ActorCritic, coeff: float):
        self.policy, self.coeff = policy, coeff

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        loc, scale = self.policy.gaussian(td, "lower")
        loc_b, scale_b = self.policy.gaussian(td, "lower", prefix=BASE)
        return self.coeff * gaussian_kl(loc, scale, loc_b, scale_b).mean()


class StageStepper(DefaultOptimizationStepper):
    """One optimiser step on the current stage's loss terms: the PPO terms of ``ppo_actors`` (and
    the critic's), plus auxiliary losses, each logged as ``loss_<name>``: the stage's own
    (``stage_aux``, which the curriculum replaces at every stage change) and the user's (``aux``,
    kept through every stage)."""

    def __init__(self):
        super().__init__()
        self.ppo_actors: set[str] | None = None  # None = every actor; set by the curriculum
        self.stage_aux: dict[str, Callable] = {}
        self.aux: dict[str, Callable] = {}

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        if self.ppo_actors is None or self.ppo_actors:
            losses = trainer.compute_loss(sub_batch)
            if self.ppo_actors is not None:
                frozen = [k for k in losses.keys() if k.startswith(("loss_objective_", "loss_entropy_"))
                          and k.rsplit("_", 1)[1] not in self.ppo_actors]
                losses = losses.exclude(*frozen)
        else:  # a supervised stage: only the critic keeps learning from the rewards
            losses = TensorDict({"loss_critic": trainer.loss_module.critic_loss(sub_batch)}, batch_size=[])
        for name, loss_fn in {**self.stage_aux, **self.aux}.items():
            losses.set(f"loss_{name}", loss_fn(sub_batch))
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        total.backward()
        grad_norm = self._compute_and_clip_grad_norm(trainer.optimizer, trainer.clip_grad_norm, trainer.clip_norm)
        losses.set("grad_norm", torch.tensor(grad_norm))
        trainer.optimizer.step()
        trainer.optimizer.zero_grad()
        return losses.detach()


class Curriculum(TrainerHookBase):
    """The stage machine (``post_steps``), its metric (``pre_steps_log``) and its checkpoint state."""

    def __init__(self, cfg: CurriculumConfig, policy: ActorCritic, task, stepper: StageStepper,
                 companions: dict, total_frames: int, full_amplitude: float,
                 carrier: Callable[[], Optional[TensorDictBase]] = lambda: None):
        """``cfg`` must have passed :func:`check_curriculum` (MappoRun checks it first).
        ``carrier``: the collector's next root (None before collection), where the base
        snapshot sets the base's memory to the lower actor's."""
        self.cfg, self.policy, self.task, self.stepper = cfg, policy, task, stepper
        self.carrier = carrier
        self.companions, self.total_frames, self.full_amplitude = companions, total_frames, full_amplitude
        self.trainer = None
        self.index, self.stage_start = 0, 0
        self._episode_s = 0.0
        self._enter(0, snapshot_base=True)

    @property
    def stage(self) -> str:
        return self.cfg.stages[self.index]

    def budget(self, stage: str) -> int:
        fraction = {"base": self.cfg.base_fraction, "init": self.cfg.init_fraction}.get(stage, 1.0)
        return int(fraction * self.total_frames)

    def _enter(self, index: int, snapshot_base: bool) -> None:
        self.index = index
        stage = self.stage
        amplitude = self.cfg.init_amplitude if stage == "init" else self.full_amplitude
        self.task.set_curriculum(amplitude_scale=amplitude, hold_upper_default=stage == "base")
        if BASE in self.companions:  # only init reads the base policy
            self.companions[BASE].awake = stage == "init"
        transformer = self.policy.transformer
        if self.policy.held_dims is not None:  # single: the held upper body sits out PPO, as dual's actor does
            self.policy.held_dims.hold(self.policy.groups["upper"] if stage == "base" else None)
        if stage == "base":
            self.stepper.ppo_actors = {transformer}
            self.stepper.stage_aux = {}
        elif stage == "init":
            if snapshot_base:  # pi_base := the lower body's policy as the base stage left it
                base = self.companions[BASE]
                base.module[0].module.load_state_dict(self.policy.nets[transformer].state_dict())
                self._continue_base_memory()
            self.stepper.ppo_actors = set()
            self.stepper.stage_aux = {"imitation_upper": UpperImitation(self.policy, self.task, self.cfg.mse_coeff),
                                      "kl_base": BaseKL(self.policy, self.cfg.kl_coeff)}
        else:
            self.stepper.ppo_actors = None
            self.stepper.stage_aux = {}

    def _continue_base_memory(self) -> None:
        """The companion's memory was built by its network before the snapshot, and a memory
        cannot be shared between networks: the new base continues from the memory of the
        network it copies, so from its first step it acts exactly as that network."""
        carrier = self.carrier()
        if carrier is None:
            return
        for own, base in zip(memory_keys(), memory_keys(BASE)):
            carrier.get(base).copy_(carrier.get(own))

    def __call__(self) -> None:
        if self.index == len(self.cfg.stages) - 1:
            return
        frames = self.trainer.collected_frames
        spent = frames - self.stage_start >= self.budget(self.stage)
        good_enough = (self.stage == "base" and self.cfg.base_until_episode_s > 0
                       and self._episode_s >= self.cfg.base_until_episode_s)
        if spent or good_enough:
            self.stage_start = frames
            self._enter(self.index + 1, snapshot_base=True)
            print(f"\ncurriculum: stage {self.stage!r} from {frames:,} frames", flush=True)

    def log(self, batch: TensorDictBase) -> dict:
        done = batch.get(("next", "done")).squeeze(-1)
        if done.any():
            steps = batch.get(("next", "info", "episode_length"))[done]
            self._episode_s = float(steps.mean()) * self.task.dt
        return {"curriculum/stage": float(STAGES.index(self.stage))}

    def register(self, trainer, name: str = "curriculum"):
        self.trainer = trainer
        trainer.register_op("pre_steps_log", self.log)
        trainer.register_op("post_steps", self)

    def state_dict(self) -> dict:
        return {"index": self.index, "stage_start": self.stage_start, "episode_s": self._episode_s}

    def load_state_dict(self, state: dict) -> None:
        self.stage_start, self._episode_s = state["stage_start"], state["episode_s"]
        self._enter(state["index"], snapshot_base=False)  # the base's weights come with the modules
