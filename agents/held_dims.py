"""The whole-body Gaussian of the single architecture, with the dimensions the env holds left out.

In the curriculum's ``base`` stage the env holds the upper body at its default pose, so the
upper-body actions reach nothing. The dual architecture's upper actor simply sits out PPO there.
The single architecture's one Gaussian covers both groups, and its PPO loss would still count the
upper-body dimensions: their log-probability ratio adds noise to every clipped ratio, the
gradient of their means and stds (a random walk driven by advantages they cannot affect) flows
into the shared transformer, and the entropy bonus widens their std with nothing to pull it back.
:class:`HeldDimsNormal` leaves held dimensions out of the log-probability and the entropy, so the
whole-body actor learns in base exactly what the dual lower actor does, and sampling is unchanged.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torchrl.modules import IndependentNormal


class HeldDims:
    """Which action dimensions the env holds right now (``held``: indices, or None for none).
    Shared by reference between the curriculum, which sets it, and every distribution the actor
    builds."""

    def __init__(self, num_dims: int):
        self.num_dims = num_dims
        self.held: Optional[np.ndarray] = None
        self._masks: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}

    def hold(self, dims: Optional[np.ndarray]) -> None:
        self.held = None if dims is None or not len(dims) else np.asarray(dims, dtype=np.int64)
        self._masks.clear()

    def free_mask(self, device: torch.device, dtype: torch.dtype) -> Optional[torch.Tensor]:
        """[num_dims] 1 for the free dimensions, 0 for the held ones (None while none is held)."""
        if self.held is None:
            return None
        if (device, dtype) not in self._masks:
            mask = torch.ones(self.num_dims, dtype=dtype, device=device)
            mask[torch.as_tensor(self.held, device=device)] = 0
            self._masks[device, dtype] = mask
        return self._masks[device, dtype]


class HeldDimsNormal(IndependentNormal):
    """``IndependentNormal`` whose ``log_prob`` and ``entropy`` sum over the free dimensions only."""

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, held: HeldDims, **kwargs):
        super().__init__(loc, scale, **kwargs)
        self._free = held.free_mask(loc.device, loc.dtype)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._free is None:
            return super().log_prob(value)
        return (self.base_dist.log_prob(value) * self._free).sum(-1)

    def entropy(self) -> torch.Tensor:
        if self._free is None:
            return super().entropy()
        return (self.base_dist.entropy() * self._free).sum(-1)
