"""The trained policy as plain torch, for a robot's 50 Hz loop or a teleoperation client.

No TensorDict, no distribution objects: one observation step in, joint actions out.
:class:`PolicyStep` is that step as a module over explicit transformer memory (what
:mod:`.export` writes to ONNX); :class:`DeployedPolicy` keeps the memory inside and clears it
with :meth:`DeployedPolicy.reset`. Both compute exactly the deterministic actions of the
training modules (the Gaussian means), clipped to the env's action bounds.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .networks import LowerActor, MLPActor
from .onnx_policy import checked_window


class PolicyStep(nn.Module):
    """(upper window [B, U], lower window [B, L], memory, valid) -> (actions [B, ndof] in the
    robot's joint order, clipped to ``bounds`` as the env clips them, memory', valid').
    ``upper=None`` for the single-transformer architecture, whose transformer acts for every
    joint.

    It holds the given networks themselves, not copies, and puts them in eval mode; they have
    no dropout or batch norm, so that changes nothing for a training run that shares them. Its
    own tensors (joint order, bounds, the initial memory) are made on the networks' device."""

    def __init__(self, transformer: LowerActor, bounds: tuple[np.ndarray, np.ndarray],
                 upper: MLPActor | None = None, upper_idx: np.ndarray | None = None,
                 lower_idx: np.ndarray | None = None):
        super().__init__()
        self.transformer, self.upper = transformer.eval(), None if upper is None else upper.eval()
        device = next(transformer.parameters()).device  # a CUDA run's networks stay where they are
        # [upper actions, lower actions][order] puts every action at its joint's index
        order = None if upper is None else torch.as_tensor(np.argsort(np.concatenate([upper_idx, lower_idx])),
                                                           device=device)
        self.register_buffer("order", order, persistent=False)
        for name, bound in zip(("low", "high"), bounds):  # per joint, robot order
            self.register_buffer(name, torch.as_tensor(bound, dtype=torch.float32, device=device), persistent=False)

    def initial_memory(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """An episode's start: no valid memory slot."""
        shape, device = self.transformer.transformer.memory_shape(), self.low.device
        return (torch.zeros(batch, *shape, device=device),
                torch.zeros(batch, shape[0], dtype=torch.bool, device=device))

    def forward(self, upper_obs: torch.Tensor, lower_obs: torch.Tensor, memory: torch.Tensor,
                valid: torch.Tensor):
        loc, _, memory, valid = self.transformer(lower_obs, memory, valid)
        if self.upper is not None:
            upper_loc, _ = self.upper(upper_obs)
            loc = torch.cat([upper_loc, loc], dim=-1)[:, self.order]
        return loc.clamp(self.low, self.high), memory, valid


class DeployedPolicy:
    """``step`` (``ActorCritic.policy_step()``) with its memory kept inside, for one robot whose
    PD targets are ``default_pose + action_scale * action``. The memory lives on the step's device
    as of the last :meth:`reset`: after moving ``step``, call :meth:`reset`."""

    def __init__(self, step: PolicyStep, default_pose: np.ndarray, action_scale: float):
        self.step = step.eval()
        self.default_pose, self.action_scale = default_pose, action_scale
        # the widths its networks read: the upper MLP's input; the lower window is any number of
        # per-step observations, of which the transformer reads the newest
        self._upper_width = None if step.upper is None else step.upper.head.mean[0].in_features
        self._step_obs = step.transformer.step_obs_dim
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the memory. Fresh tensors, not an in-place zeroing: the memory
        :meth:`act` leaves is an inference tensor, which cannot be changed outside inference mode."""
        self._memory, self._valid = self.step.initial_memory()

    @torch.inference_mode()
    def act(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """Actions within the bounds (robot joint order) from the two agents' observation windows."""
        upper = checked_window("upper_obs", upper_obs, (self._upper_width,))
        lower = checked_window("lower_obs", lower_obs, (None,))
        if lower.size == 0 or lower.size % self._step_obs:
            raise ValueError(f"lower_obs: {lower.size} values are not a whole number (>= 1) of steps of "
                             f"{self._step_obs}")
        device = self.step.low.device  # the networks' (numpy in and out either way)
        actions, self._memory, self._valid = self.step(torch.from_numpy(upper)[None].to(device),
                                                       torch.from_numpy(lower)[None].to(device),
                                                       self._memory, self._valid)
        return actions[0].cpu().numpy()

    def targets(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """PD position targets (rad): default pose + action_scale * action."""
        return self.default_pose + self.action_scale * self.act(upper_obs, lower_obs)
