"""Checkpoints: written atomically (temp file + rename), complete enough to resume bit for bit.

A checkpoint holds the networks, the optimiser, the trainer and collector counters, the
collector's in-flight tensordict (latest observations and the transformer memory), the whole
simulator/task state, every registered hook's state, the torch RNG, and the resolved config.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from jaeger_marl.atomic import atomic_write

from .config import TrainConfig


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temp file in the same directory, then rename over ``path``."""
    with atomic_write(path) as f:
        torch.save(obj, f)


def saved_config(state: dict[str, Any], path: str | Path) -> TrainConfig:
    """The config a loaded checkpoint was written with, or an error naming the file."""
    try:
        return TrainConfig.from_dict(state["config"])
    except ValueError as exc:
        raise ValueError(f"{path}: its config: {exc}") from None


def first_non_finite(module: torch.nn.Module) -> str | None:
    """The name of ``module``'s first parameter holding NaN or inf, or None: what a diverged
    update leaves behind."""
    return next((key for key, parameter in module.named_parameters() if not parameter.isfinite().all()), None)


def refuse_non_finite(module: torch.nn.Module, what: str) -> None:
    """A ValueError if a loaded network (``what``: the file and network) cannot be acted with."""
    key = first_non_finite(module)
    if key is not None:
        raise ValueError(f"{what} hold NaN or inf ({key}; saved by a run that diverged); nothing to act with")


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable checkpoint ({exc})") from exc
    if not isinstance(state, dict) or "config" not in state or "modules" not in state:
        raise ValueError(f"{path}: not a jaeger_marl checkpoint (missing 'config'/'modules')")
    return state
