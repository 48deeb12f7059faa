"""Export a trained policy's 50 Hz step to ONNX, checked against torch before it is kept.

The file holds :class:`~.deploy.PolicyStep`'s graph over a batch of B robots: inputs
``upper_obs`` [B, U] and ``lower_obs`` [B, L] (the agents' observation windows), ``memory``
[B, M, blocks, D] and ``memory_valid`` [B, M]; outputs ``actions`` [B, ndof] (robot joint order,
within the env's action bounds), ``memory_out`` and ``memory_valid_out``, which the next step
takes as its memory.
Metadata (key ``jaeger_marl``, JSON) names the robot, its joint order and agent groups, default
pose and action scale, the sizes, and the training configuration, so that
:class:`~.onnx_policy.OnnxPolicy` needs nothing else and ``jaeger-marl eval`` can score the file
in the checkpoint's own evaluation.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from jaeger_marl import ExportRefused, MissingExtra
from jaeger_marl.atomic import atomic_path
from jaeger_marl.robots import Robot
from jaeger_marl.task import WbcTask

from .deploy import PolicyStep
from .onnx_policy import INPUTS, METADATA_KEY, OUTPUTS, OnnxPolicy

# The largest |action| difference to torch accepted. Both run float32 and sum in different orders:
# on strongly non-linear weights torch strays from a float64 reference by up to 5e-4 and
# onnxruntime by up to 7e-4 (docs/training.md).
TOLERANCE = 1e-3
CHECK_STEPS = 50


def require_exporter() -> None:
    """Raise :class:`~jaeger_marl.MissingExtra` unless torch's ONNX exporter can run (it builds
    the graph with onnxscript); cheap, so callers check before any slow work."""
    if importlib.util.find_spec("onnxscript") is None:
        raise MissingExtra("ONNX export needs the [deploy] extra: pip install 'jaeger-marl[deploy]'")


def export_onnx(step: PolicyStep, robot: Robot, upper_width: int, lower_width: int, path: str | Path,
                *, config: dict | None = None, task: WbcTask | None = None,
                check_steps: int = CHECK_STEPS, seed: int = 0) -> float:
    """Write ``step`` (observation windows of ``upper_width`` and ``lower_width`` values) to
    ``path`` and return the largest action difference between onnxruntime and torch over
    ``check_steps`` chained steps of random observations, for one robot and for a batch of three,
    and, given a ``task`` of the run's configuration, of the observations its worlds produce while
    ``step`` drives them (memory carried, an episode start half-way). A file whose difference
    exceeds :data:`TOLERANCE`, or is not finite, is not kept. ``config``: the training
    configuration (``TrainConfig.to_dict()``), stored so that the file can be evaluated like its
    checkpoint."""
    require_exporter()
    if check_steps < 4:  # memory restarts at step 0 and half-way: each half must carry it once
        raise ValueError(f"check_steps must be at least 4, got {check_steps}")
    step = copy.deepcopy(step).cpu().eval()  # onnxruntime runs on the CPU; the caller's networks stay put
    # A batch of two, not one, traces the batch as a dimension: torch.export specialises size 1.
    memory, valid = step.initial_memory(2)
    example = (torch.zeros(2, upper_width), torch.zeros(2, lower_width), memory, valid)
    batch = torch.export.Dim("batch")
    meta = {"robot": robot.name, "joint_names": list(robot.joint_names),
            "upper_idx": robot.upper_idx.tolist(), "lower_idx": robot.lower_idx.tolist(),
            "default_pose": robot.default_pose.tolist(), "action_scale": float(robot.action_scale),
            "upper_width": upper_width, "lower_width": lower_width,
            "memory_shape": list(memory.shape[1:]), "config": config}
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    exporter_log.setLevel(logging.ERROR)  # its notes on its own internals (absent torchvision ops)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(step, example, dynamo=True, verbose=False,
                                        input_names=list(INPUTS), output_names=list(OUTPUTS),
                                        dynamic_shapes=tuple({0: batch} for _ in example))
    finally:
        exporter_log.setLevel(level)
    program.model.metadata_props[METADATA_KEY] = json.dumps(meta)
    with atomic_path(path) as tmp:
        program.save(str(tmp))
        generator = torch.Generator().manual_seed(seed)
        exported = OnnxPolicy(tmp)
        worst = _largest_difference(step, exported, [
            random_windows(upper_width, lower_width, batch, check_steps, generator) for batch in (1, 3)])
        if task is not None and worst <= TOLERANCE:
            worst = max(worst, _largest_difference(step, exported, [rollout_windows(step, task, check_steps)]))
        if not worst <= TOLERANCE:
            raise ExportRefused(f"the exported graph's actions differ from torch's by {worst:.2e} "
                                f"(> {TOLERANCE:g}); {path} not written")
    return worst


# One step's inputs: the upper and lower observation windows [B, width], and whether it starts
# an episode (every memory cleared).
Window = tuple[torch.Tensor, torch.Tensor, bool]


def random_windows(upper_width: int, lower_width: int, batch: int, steps: int,
                   generator: torch.Generator) -> list[Window]:
    """Standard-normal windows: inputs far wider than a run's, for every unit of the graph."""
    return [(torch.randn(batch, upper_width, generator=generator),
             torch.randn(batch, lower_width, generator=generator), k in (0, steps // 2))
            for k in range(steps)]


def rollout_windows(step: PolicyStep, task: WbcTask, steps: int) -> list[Window]:
    """The windows of ``task``'s worlds while ``step`` drives them from a reset, all worlds reset
    again half-way: the observations a deployed policy meets. A world that falls is stepped on
    (its observations stay real); its episode's end does not matter to the check."""
    windows = []
    with torch.inference_mode():
        for k in range(steps):
            start = k in (0, steps // 2)
            if start:
                task.reset()
                memory, valid = step.initial_memory(task.num_worlds)
            upper, lower = torch.from_numpy(task.upper_obs.copy()), torch.from_numpy(task.lower_obs.copy())
            windows.append((upper, lower, start))
            actions, memory, valid = step(upper, lower, memory, valid)
            if not torch.isfinite(actions).all():
                raise ExportRefused(f"the torch step's actions are not finite at step {k} of the run's "
                                    f"own task; nothing to compare the exported graph with")
            task.step(actions.numpy())
    return windows


def _largest_difference(step: PolicyStep, exported: OnnxPolicy, sequences: list[list[Window]]) -> float:
    """The largest |action| difference over every sequence, each run from its own memory, or inf
    as soon as either side's actions are not finite."""
    worst = 0.0
    with torch.inference_mode():
        for sequence in sequences:
            for upper, lower, start in sequence:
                if start:
                    memory, valid = step.initial_memory(len(upper))
                    onnx_memory = memory.numpy(), valid.numpy()
                actions, memory, valid = step(upper, lower, memory, valid)
                onnx_actions, *onnx_memory = exported.run(upper.numpy(), lower.numpy(), *onnx_memory)
                difference = float(np.abs(onnx_actions - actions.numpy()).max())
                if not np.isfinite(difference):  # max() would skip a NaN
                    return float("inf")
                worst = max(worst, difference)
    return worst
