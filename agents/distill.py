"""Distillation of the root-mode and pose-mode controllers into one dual-level network (paper
section 3.3, last paragraph), DAgger style, on the TorchRL trainer.

Two batched envs run side by side, one per mode (root mode's lower-body reference is zero, so the
student sees which mode it is in). In each, the *student* acts (deterministic means: the states
are the student's own, as in DAgger) and the *matching teacher*, a frozen companion with its own
transformer memory, records its action means under ``("teacher", ...)``. A
:class:`MixedCollector` concatenates the two modes' batches; the loss is the mean squared error
between the student's and the teacher's action means, per group. The student is saved as an
ordinary checkpoint (``jaeger-marl eval --mode root|pose`` evaluates it in either mode).

    jaeger-marl distill --root RUN_A/checkpoints/last.pt --pose RUN_B/checkpoints/last.pt
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import LossModule
from torchrl.trainers import DefaultOptimizationStepper, Trainer

from jaeger_marl.task import TaskConfig

from . import checkpoint as ckpt
from .config import TrainConfig, write_config
from .hooks import FiniteGuard, MinibatchIterator, TorchThreads
from .policy import GROUPS, MEMORY, MEMORY_VALID, ActorCritic, build_policy
from .run_logger import RunLogger
from .trainer import make_env, refuse_existing_run

TEACHER = "teacher"
MODES = ("root", "pose")


def load_teacher(path: str | Path, mode: str) -> tuple[TrainConfig, dict]:
    state = ckpt.load(path)
    cfg = TrainConfig.from_dict(state["config"])
    if cfg.run.mode != mode:
        raise ValueError(f"--{mode}: {path} was trained in {cfg.run.mode!r} mode, not {mode!r}")
    if cfg.model.architecture != "dual":
        raise ValueError(f"--{mode}: {path} is a {cfg.model.architecture!r} policy; distillation "
                         "takes dual-level teachers")
    return cfg, state["modules"]


def _histories(cfg: TrainConfig) -> tuple[int, int]:
    """The (upper, lower) observation history, in steps, of a run's task."""
    task = TaskConfig.from_kwargs(mode=cfg.run.mode, **cfg.task)
    return task.upper_history, task.lower_history


class MixedCollector:
    """Iterates several collectors in lockstep and yields their batches concatenated along the
    world dimension, keeping only ``keys`` (the modes' info entries differ)."""

    init_random_frames = 0  # read by the Trainer

    def __init__(self, collectors: list[Collector], keys: list):
        self.collectors, self.keys = collectors, keys

    def __iter__(self):
        for batches in zip(*self.collectors):
            yield torch.cat([b.select(*self.keys) for b in batches], dim=0)

    def shutdown(self) -> None:
        for c in self.collectors:
            c.shutdown()


class TeacherImitation(LossModule):
    """``loss_imitation_<group>``: MSE between the student's and the recorded teacher's means."""

    def __init__(self, student: ActorCritic, teacher: ActorCritic):
        super().__init__()
        self.student, self.teacher = student, teacher
        self.actors = torch.nn.ModuleDict(student.actors)  # the parameters the optimiser steps

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        out = {}
        for group in GROUPS:
            loc, _ = self.student.gaussian(td, group)
            target, _ = self.teacher.gaussian(td, group, prefix=TEACHER)
            out[f"loss_imitation_{group}"] = (loc - target).pow(2).mean()
        return TensorDict(out, batch_size=[])


class DistillRun:
    """The student, the two modes' envs with their teachers, and a trainer of the imitation loss."""

    def __init__(self, teachers: dict[str, str | Path], run_dir: str | Path, total_frames: int,
                 lr: float = 3e-4, progress_bar: bool = True):
        loaded = {mode: load_teacher(teachers[mode], mode) for mode in MODES}
        robots = {cfg.run.robot for cfg, _ in loaded.values()}
        if len(robots) != 1:
            raise ValueError(f"the teachers are for different robots: {sorted(robots)}")
        histories = {mode: _histories(cfg) for mode, (cfg, _) in loaded.items()}
        if len(set(histories.values())) != 1:  # one student network reads both modes' observations
            raise ValueError("the teachers observe different histories (upper, lower steps: "
                             + ", ".join(f"{mode} {h}" for mode, h in histories.items()) + "); the student "
                             "observes one: distil teachers trained with the same task.upper_history "
                             "and task.lower_history")
        self.cfg = TrainConfig.from_dict(loaded["root"][0].to_dict())  # the student: the root teacher's sizes
        self.cfg.run.total_frames, self.cfg.recipe = total_frames, "distilled"
        self.cfg.mode_tasks = {mode: dict(cfg.task) for mode, (cfg, _) in loaded.items()}
        self.cfg.curriculum.stages = ("rl",)
        half, worlds = self.cfg.ppo.frames_per_batch // 2, self.cfg.run.num_worlds // 2
        if worlds < 1 or half % worlds:
            raise ValueError(f"distillation splits run.num_worlds ({self.cfg.run.num_worlds}) and "
                             f"ppo.frames_per_batch ({self.cfg.ppo.frames_per_batch}) between the two "
                             "modes: half the batch must be a multiple of half the worlds")
        self.dir = Path(run_dir)
        self.checkpoint_path = self.dir / "checkpoints" / "last.pt"
        refuse_existing_run(self.dir, resumable=False)
        threads = TorchThreads(self.cfg.run.torch_threads, self.cfg.run.update_threads)
        # Not the run's seed: the student has the root teacher's sizes, and with its seed too it
        # would start at that teacher's own initial weights.
        torch.manual_seed(self.cfg.run.seed + 1)

        collectors, self.envs, self.teachers = [], {}, {}
        self.student = None
        for mode, (teacher_cfg, modules) in loaded.items():
            # Each mode's env is the one its teacher was trained in (task settings included),
            # with the student's memory beside the teacher's.
            mode_cfg = TrainConfig.from_dict(teacher_cfg.to_dict())
            mode_cfg.model, mode_cfg.run.device = self.cfg.model, self.cfg.run.device  # one student, one device
            env = make_env(mode_cfg, num_worlds=worlds, seed=self.cfg.run.seed,
                           companions={TEACHER: teacher_cfg.model})
            if self.student is None:
                self.student = build_policy(env, self.cfg.model)
                for module in self.student.modules().values():
                    module.to(env.device)
            teacher = build_policy(env, teacher_cfg.model)
            for name, module in teacher.modules().items():
                module.load_state_dict(modules[name])
                module.to(env.device)
            companion = teacher.frozen_copy(TEACHER)
            collectors.append(Collector(env, TensorDictSequential(self.student.acting, companion),
                                        frames_per_batch=half, total_frames=total_frames // 2,
                                        device=env.device,
                                        exploration_type=ExplorationType.DETERMINISTIC,
                                        auto_register_policy_transforms=False,
                                        return_same_td=True))  # MixedCollector copies out
            self.envs[mode], self.teachers[mode] = env, teacher
        teacher_keys = [(TEACHER, name) for name in self.teachers["root"].nets]
        keys = [("upper", "observation"), ("lower", "observation"), MEMORY, MEMORY_VALID,
                ("next", "done"), *teacher_keys]
        self.collector = MixedCollector(collectors, keys)
        # Both teachers are dual-level, so one of them reads the recorded labels for either mode.
        self.loss = TeacherImitation(self.student, self.teachers["root"])
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr)
        self.dir.mkdir(parents=True, exist_ok=True)  # only once every input has been checked
        write_config(self.cfg, self.dir)
        self.logger = RunLogger(self.dir)
        self.trainer = Trainer(collector=self.collector, total_frames=total_frames, frame_skip=1,
                               optim_steps_per_batch=self.cfg.ppo.num_minibatches, loss_module=self.loss,
                               optimizer=self.optimizer, optimization_stepper=DefaultOptimizationStepper(),
                               logger=self.logger, clip_grad_norm=True,
                               clip_norm=self.cfg.ppo.max_grad_norm, progress_bar=progress_bar,
                               log_interval=self.cfg.ppo.frames_per_batch - 1,
                               num_epochs=self.cfg.ppo.num_epochs, save_trainer_interval=10**18)
        MinibatchIterator(self.cfg.ppo.num_minibatches, seed=self.cfg.run.seed).register(self.trainer)
        threads.register(self.trainer)
        FiniteGuard(self.student.modules(), "Distil again with a lower --lr").register(self.trainer)

    def train(self) -> Path:
        self.trainer.train()
        state = {"config": self.cfg.to_dict(),
                 "modules": {k: m.state_dict() for k, m in self.student.modules().items()}}
        ckpt.atomic_save(state, self.checkpoint_path)
        self.logger.close()
        return self.checkpoint_path
