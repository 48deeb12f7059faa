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


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temp file in the same directory, then rename over ``path``."""
    with atomic_write(path) as f:
        torch.save(obj, f)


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
