"""An exported ``.onnx`` file as a TensorDict actor of the batched env, so that ``jaeger-marl eval``
and ``play`` score and show the deployment artefact itself, through the same evaluation as its
checkpoint. It reads and writes the keys the training modules do (the observations and the
transformer memory that the env's primer clears at every reset; the actions and the memory's
successor under ``"next"``)."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from .config import TrainConfig
from .onnx_policy import OnnxPolicy
from .policy import MEMORY, MEMORY_VALID


class OnnxActor:
    def __init__(self, path: str | Path, threads: int = 1):
        self.policy = OnnxPolicy(path, threads=threads)
        if not self.policy.metadata.get("config"):
            raise ValueError(f"{path}: exported without its training configuration; export it again")
        meta = self.policy.metadata
        missing = [key for key in ("upper_idx", "lower_idx") if key not in meta]  # OnnxPolicy needs neither
        if missing:
            raise ValueError(f"{path}: its metadata lacks {missing} (each group's joints); export it again")
        self.groups = {"upper": torch.as_tensor(meta["upper_idx"]), "lower": torch.as_tensor(meta["lower_idx"])}

    @property
    def config(self) -> TrainConfig:
        """The configuration of the run the file was exported from, on the CPU, where onnxruntime
        runs the file (a run trained on CUDA is scored on a machine without a GPU too)."""
        cfg = TrainConfig.from_dict(self.policy.metadata["config"])
        cfg.run.device = "cpu"
        return cfg

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        window = {g: td.get((g, "observation"))[:, 0].cpu().numpy() for g in self.groups}
        actions, memory, valid = self.policy.run(window["upper"], window["lower"],
                                                 td.get(MEMORY).cpu().numpy(), td.get(MEMORY_VALID).cpu().numpy())
        actions = torch.as_tensor(actions, device=td.device)
        for group, joints in self.groups.items():
            td.set((group, "action"), actions[:, joints].unsqueeze(1))
        td.set(("next", MEMORY), torch.as_tensor(memory, device=td.device))
        td.set(("next", MEMORY_VALID), torch.as_tensor(valid, device=td.device))
        return td
