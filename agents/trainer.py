"""The MAPPO training run on ``torchrl.trainers.Trainer``.

:class:`MappoRun` builds the batched env, the two actors and the critic, the collector, the
per-group PPO loss and the trainer, then registers the recipe as hooks (advantage, minibatches,
statistics, checkpoints). Everything a run writes goes to its directory: ``config.json`` (the
resolved config), ``metrics.csv`` and TensorBoard events, ``checkpoints/last.pt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.trainers import Trainer, TrainerHookBase

from jaeger_marl.envs.torchrl_env import HumanoidWbcTorchEnv, PrimedEnv
from jaeger_marl.task import TaskConfig, WbcTask

from . import checkpoint as ckpt
from .config import ModelConfig, TrainConfig, check, write_config
from .curriculum import BASE, Curriculum, StageStepper, check_curriculum, needs_base_companion
from .hooks import (AdvantageHook, FiniteGuard, MinibatchIterator, ReturnScale, StatelessHook,
                    TorchThreads, TrainingStats)
from .run_logger import RunLogger
from .mappo import GroupPPOLoss, make_gae
from .policy import ActorCritic, build_policy, memory_specs


def make_env(cfg: TrainConfig, num_worlds: int | None = None, seed: int | None = None,
             companions: dict[str, ModelConfig] | None = None) -> PrimedEnv:
    """The batched env of a config, with the transformer-memory primer of the acting policy and
    of any ``companions`` (prefix -> their model config)."""
    base = HumanoidWbcTorchEnv(cfg.run.robot, cfg.run.mode, num_worlds or cfg.run.num_worlds,
                               device=cfg.run.device, seed=cfg.run.seed if seed is None else seed,
                               **cfg.task)
    return PrimedEnv(base, memory_specs(base, {"": cfg.model, **(companions or {})}))


def make_task(cfg: TrainConfig, num_worlds: int, seed: int | None = None) -> WbcTask:
    """The task of a config without a front-end (what ``make_env``'s env steps), for code that
    drives the worlds itself: the rsl_rl baseline, the export's check."""
    return WbcTask(cfg.run.robot, num_worlds, TaskConfig.from_kwargs(mode=cfg.run.mode, **cfg.task),
                   seed=cfg.run.seed if seed is None else seed)


def config_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between two nested config dicts, as "key: a -> b"."""
    out = []
    for key in sorted(a.keys() | b.keys()):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += config_differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}: {x!r} -> {y!r}")
    return out


def run_name(cfg: TrainConfig) -> str:
    return cfg.run.name or f"{cfg.run.robot}-{cfg.run.mode}-{cfg.recipe}-{cfg.preset}-s{cfg.run.seed}"


def fresh_run_dir(cfg: TrainConfig) -> Path:
    """``run_dir/<name>``, or ``<name>-2``, ``-3``, ... if taken: a new run never lands in an old
    one, finished, killed before its first checkpoint, or of another recipe (rsl_rl's)."""
    base = Path(cfg.run.run_dir) / run_name(cfg)
    candidate, k = base, 1
    while candidate.exists():
        k += 1
        candidate = base.with_name(f"{base.name}-{k}")
    return candidate


# What a resume restores beyond the config and the networks (MappoRun.state_dict; "cuda_rng" is
# optional, older checkpoints lack it).
TRAINING_STATE = ("optimizer", "trainer", "collector", "env", "hooks", "torch_rng")
# What a diverged run says to do: a resume would replay the same updates into the same NaN.
RESTART_LOWER = ("The last checkpoint, if one was written, is the last good state, but a resume would diverge "
                 "again at the same frame: start a new run with a lower ppo.lr or ppo.max_grad_norm")


def refuse_existing_run(run_dir: Path, resumable: bool = True) -> None:
    """A FileExistsError if ``run_dir`` holds a run of any recipe: a MAPPO checkpoint (a trained or
    distilled one) or an rsl_rl policy (a new run would replace its config.json and eval.json).
    ``resumable``: the message offers ``--resume``."""
    if (Path(run_dir) / "checkpoints" / "last.pt").exists():
        hint = f"continue it with --resume {run_dir} or choose" if resumable else "choose"
        raise FileExistsError(f"{run_dir} already holds a run (checkpoints/last.pt); {hint} another --run-dir")
    if (Path(run_dir) / "policy.pt").exists():
        raise FileExistsError(f"{run_dir} already holds an rsl_rl run (policy.pt); choose another --run-dir")


class Checkpointer(StatelessHook):
    """``post_steps``: save every ``every`` frames and after the last batch.

    (Not at ``shutdown``: by then the trainer has shut the collector down.)"""

    def __init__(self, run: "MappoRun", every: int):
        self.run, self.every = run, every
        self._last = run.trainer.collected_frames

    def __call__(self):
        frames = self.run.trainer.collected_frames
        if frames - self._last >= self.every or frames >= self.run.trainer.total_frames:
            self._last = frames
            self.run.save_checkpoint()

    def register(self, trainer, name: str = "checkpointer"):
        trainer.register_op("post_steps", self)


class WallClockBudget(StatelessHook):
    """``post_steps``: checkpoint and stop once ``minutes`` of wall time have passed in this
    process (a resumed run gets a fresh budget)."""

    def __init__(self, run: "MappoRun", minutes: float):
        self.run, self.seconds = run, 60.0 * minutes
        self._start = time.perf_counter()

    def __call__(self):
        if time.perf_counter() - self._start >= self.seconds:
            self.run.save_checkpoint()
            self.run.trainer.request_stop(f"wall-clock budget of {self.seconds / 60:g} min used")

    def register(self, trainer, name: str = "wall_clock_budget"):
        trainer.register_op("post_steps", self)


class MappoRun:
    """One training run: build with a config, then ``train()``.

    ``resume=True`` continues the run in ``run_dir`` from its last checkpoint, exactly where it
    stopped; without it an existing run there is never overwritten.
    """

    def __init__(self, cfg: TrainConfig, run_dir: str | Path | None = None, progress_bar: bool = True,
                 resume: bool = False):
        check(cfg)  # also a config built in code or read back for a resume
        self.cfg = cfg
        ppo = cfg.ppo
        # Bad settings fail before the run directory is touched.
        check_curriculum(cfg.curriculum, cfg.task)
        threads = TorchThreads(cfg.run.torch_threads, cfg.run.update_threads)
        torch.manual_seed(cfg.run.seed)
        self.dir = Path(run_dir) if run_dir is not None else fresh_run_dir(cfg)
        self.checkpoint_path = self.dir / "checkpoints" / "last.pt"
        saved = self._saved_state(resume)
        with_base = needs_base_companion(cfg.curriculum)
        self.env = make_env(cfg, companions={BASE: cfg.model} if with_base else None)
        self.policy: ActorCritic = build_policy(self.env, cfg.model)
        # Only now that the env and the networks could be built (motion library, task options,
        # sizes): a failed start leaves no run directory behind.
        self.dir.mkdir(parents=True, exist_ok=True)
        write_config(cfg, self.dir)
        self.companions = {BASE: self.policy.frozen_copy(BASE, (self.policy.transformer,))} if with_base else {}
        for module in (*self.policy.modules().values(), *self.companions.values()):
            module.to(cfg.run.device)
        # The curriculum sets the task's knobs for its first stage before the collector's first
        # reset, so the first episodes already start as that stage has them.
        self.stepper = StageStepper()
        curriculum = Curriculum(cfg.curriculum, self.policy, self.env.base_env.task, self.stepper,
                                self.companions, cfg.run.total_frames,
                                full_amplitude=cfg.task.get("amplitude_scale", 1.0),
                                carrier=lambda: getattr(self.collector, "_carrier", None))
        # return_same_td: every hook is done with a batch before the next one is collected into
        # the same buffers, so the collector's defensive copy of each batch (~90 MB at N = 64)
        # is skipped.
        self.collector = Collector(self.env, TensorDictSequential(self.policy.acting, *self.companions.values()),
                                   frames_per_batch=ppo.frames_per_batch, total_frames=cfg.run.total_frames,
                                   device=cfg.run.device, auto_register_policy_transforms=False,
                                   return_same_td=True)
        self.loss = GroupPPOLoss(self.policy, ppo)
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=ppo.lr, betas=tuple(ppo.betas),
                                          fused=True)
        self.logger = RunLogger(self.dir, fresh=saved is None)
        self.trainer = Trainer(collector=self.collector, total_frames=cfg.run.total_frames, frame_skip=1,
                               optim_steps_per_batch=ppo.num_minibatches, loss_module=self.loss,
                               optimizer=self.optimizer,
                               optimization_stepper=self.stepper,
                               logger=self.logger, clip_grad_norm=True,
                               clip_norm=ppo.max_grad_norm, progress_bar=progress_bar,
                               log_interval=ppo.frames_per_batch - 1, num_epochs=ppo.num_epochs,
                               save_trainer_interval=10**18)
        scale = ReturnScale(ppo.gamma, cfg.run.num_worlds)
        self.hooks = {
            "torch_threads": threads,
            "return_scale": scale,
            "advantage": AdvantageHook(make_gae(self.policy, ppo), scale),
            "minibatches": MinibatchIterator(ppo.num_minibatches, seed=cfg.run.seed),
            "training_stats": TrainingStats(self.env.base_env.reward_term_names),
            "finite_guard": FiniteGuard(self.policy.modules(), RESTART_LOWER),  # before anything saves
            "curriculum": curriculum,
        }
        for name, hook in self.hooks.items():
            hook.register(self.trainer, name=name)
        # The savers join the loop when training starts, after the hooks a user registers: run
        # last in post_steps, they save what every hook left after its batch.
        self._savers = {"checkpointer": Checkpointer(self, cfg.run.checkpoint_every_frames)}
        if cfg.run.max_minutes > 0:
            self._savers["wall_clock_budget"] = WallClockBudget(self, cfg.run.max_minutes)
        self.hooks.update(self._savers)
        # A resumed run's saved states of the hooks a user registers after construction
        # (register_hook restores each; train() refuses to start while any is left)
        self._pending_hook_states: dict[str, dict] = {}
        if saved is not None:
            self._restore(saved)

    def _saved_state(self, resume: bool) -> dict | None:
        """The checkpoint to resume from, checked before anything in the run directory changes."""
        if not resume:
            refuse_existing_run(self.dir)
            return None
        state = ckpt.load(self.checkpoint_path)
        missing = [key for key in TRAINING_STATE if key not in state]
        if missing:  # a distilled student's checkpoint holds the config and the networks only
            raise ValueError(f"{self.checkpoint_path} holds no training state to resume (no {', '.join(missing)}): "
                             "a distilled student is a finished policy; distil again into a new --run-dir, "
                             "or train from its teachers")
        # Settings added since the checkpoint was written take their defaults in both.
        differ = config_differences(ckpt.saved_config(state, self.checkpoint_path).to_dict(), self.cfg.to_dict())
        if differ:
            raise ValueError(f"{self.checkpoint_path} was written with a different config ({', '.join(differ)}); "
                             "resume with the run's own config.json (jaeger-marl train --resume RUN_DIR)")
        return state

    # ------------------------------------------------------------------------------ hooks API
    def register_hook(self, name: str, hook: TrainerHookBase) -> None:
        """Add behaviour to the loop (curriculum stages, distillation); saved in checkpoints."""
        if name in self.hooks:
            raise ValueError(f"a hook named {name!r} is already registered")
        self.hooks[name] = hook
        hook.register(self.trainer, name=name)
        if name in self._pending_hook_states:  # resumed: the hook continues from its saved state
            hook.load_state_dict(self._pending_hook_states.pop(name))

    # ----------------------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        c = self.collector
        return {
            "config": self.cfg.to_dict(),
            "modules": {k: m.state_dict() for k, m in self.policy.modules().items()},
            "companions": {k: m.state_dict() for k, m in self.companions.items()},
            "optimizer": self.optimizer.state_dict(),
            "trainer": {"collected_frames": self.trainer.collected_frames,
                        "optim_count": self.trainer._optim_count},
            "collector": {"frames": c._frames, "iter": c._iter, "carrier": c._carrier.clone()},
            "env": self.env.base_env.task.state_dict(),
            "hooks": {k: h.state_dict() for k, h in self.hooks.items()},
            "torch_rng": torch.get_rng_state(),
            # on a GPU the policy samples its actions from the CUDA generators
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None,
        }

    def save_checkpoint(self) -> Path:
        ckpt.atomic_save(self.state_dict(), self.checkpoint_path)
        return self.checkpoint_path

    def _restore(self, state: dict) -> None:
        for name, module in self.policy.modules().items():
            module.load_state_dict(state["modules"][name])
        for name, module in self.companions.items():
            module.load_state_dict(state["companions"][name])
        self.optimizer.load_state_dict(state["optimizer"])
        self.trainer.collected_frames = state["trainer"]["collected_frames"]
        self.trainer._optim_count = state["trainer"]["optim_count"]
        c = self.collector
        c._frames, c._iter = state["collector"]["frames"], state["collector"]["iter"]
        c._carrier.update_(state["collector"]["carrier"])
        self.env.base_env.task.load_state_dict(state["env"])
        for name, hook_state in state["hooks"].items():
            if name in self.hooks:
                self.hooks[name].load_state_dict(hook_state)
            else:  # a hook of the user's: register_hook restores it
                self._pending_hook_states[name] = hook_state
        self.hooks["checkpointer"]._last = self.trainer.collected_frames
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None:  # checkpoints before it was saved have none
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        self.logger.truncate_after(self.trainer.collected_frames)

    def train(self) -> None:
        if self._pending_hook_states:  # training on would write a checkpoint without their state
            raise ValueError(f"{self.checkpoint_path} holds the state of hook(s) "
                             f"{sorted(self._pending_hook_states)}, which this resumed run has not "
                             "registered: register each with run.register_hook(name, hook) before train()")
        for name, saver in self._savers.items():
            saver.register(self.trainer, name=name)
        self._savers = {}  # registered once, should train() be called again
        self.trainer.train()

    def close(self) -> None:
        self.collector.shutdown()
        self.logger.close()
