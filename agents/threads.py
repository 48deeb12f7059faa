"""Torch's thread count around work that runs next to MuJoCo's thread pool.

torch's OpenMP workers spin while they wait, so on the cores MuJoCo's pool steps on they slow the
physics. Collection and evaluation therefore keep torch on few threads; the process gets its own
count back afterwards.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch


@contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Torch on ``count`` threads inside the block; the process's own count again after it."""
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
