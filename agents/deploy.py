"""The trained dual policy as plain torch, for a robot's 50 Hz loop or a teleoperation client.

No TensorDict, no distribution objects: one observation step in, joint targets out, with the
transformer memory kept inside and cleared by :meth:`DeployedPolicy.reset`. It computes exactly
the deterministic actions of the training modules (the Gaussian means).
"""

from __future__ import annotations

import numpy as np
import torch

from .networks import LowerActor, MLPActor


class DeployedPolicy:
    def __init__(self, upper: MLPActor, lower: LowerActor, upper_idx: np.ndarray, lower_idx: np.ndarray,
                 default_pose: np.ndarray, action_scale: float):
        self.upper, self.lower = upper.eval(), lower.eval()
        self.upper_idx, self.lower_idx = upper_idx, lower_idx
        self.default_pose, self.action_scale = default_pose, action_scale
        self.actions = np.zeros(len(default_pose), dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the memory. Fresh tensors, not an in-place zeroing: the memory
        :meth:`act` leaves is an inference tensor, which cannot be changed outside inference mode."""
        shape = self.lower.transformer.memory_shape()
        self._memory = torch.zeros(1, *shape)
        self._valid = torch.zeros(1, shape[0], dtype=torch.bool)

    @torch.inference_mode()
    def act(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] (robot joint order) from the two agents' observation windows."""
        upper_loc, _ = self.upper(torch.from_numpy(upper_obs)[None])
        lower_loc, _, self._memory, self._valid = self.lower(torch.from_numpy(lower_obs)[None],
                                                             self._memory, self._valid)
        self.actions[self.upper_idx] = upper_loc[0].numpy()
        self.actions[self.lower_idx] = lower_loc[0].numpy()
        return np.clip(self.actions, -1.0, 1.0)

    def targets(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """PD position targets (rad): default pose + action_scale * action."""
        return self.default_pose + self.action_scale * self.act(upper_obs, lower_obs)
