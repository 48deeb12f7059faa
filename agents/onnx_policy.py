"""A policy exported by ``jaeger-marl export`` (:mod:`.export`), run by onnxruntime.

Needs only numpy and onnxruntime (the ``[deploy]`` extra), not torch: what a robot computer
runs. The API is :class:`~.deploy.DeployedPolicy`'s: ``act`` / ``targets`` take one step's two
observation windows and keep the transformer memory inside; ``reset`` starts an episode. The
file's metadata carries the robot's joint order, default pose and action scale.
"""

from __future__ import annotations

import json
import numbers
from pathlib import Path

import numpy as np

from jaeger_marl import MissingExtra

METADATA_KEY = "jaeger_marl"
INPUTS = ("upper_obs", "lower_obs", "memory", "memory_valid")
OUTPUTS = ("actions", "memory_out", "memory_valid_out")
REQUIRED_METADATA = ("robot", "joint_names", "default_pose", "action_scale", "upper_width", "lower_width",
                     "memory_shape")


class OnnxPolicy:
    """``path``: an exported ``.onnx`` file; ``threads``: onnxruntime's intra-op threads (one
    suits a batch of one next to a control loop)."""

    def __init__(self, path: str | Path, threads: int = 1):
        try:
            import onnxruntime
        except ImportError as exc:
            raise MissingExtra("OnnxPolicy needs onnxruntime: pip install 'jaeger-marl[deploy]'") from exc
        if not isinstance(threads, numbers.Integral) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"exported policy not found: {path}")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
        try:
            self._session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise ValueError(f"{path}: not a readable ONNX model ({exc})") from exc
        meta = self._session.get_modelmeta().custom_metadata_map
        names = (tuple(i.name for i in self._session.get_inputs()),
                 tuple(o.name for o in self._session.get_outputs()))
        if METADATA_KEY not in meta or names != (INPUTS, OUTPUTS):
            raise ValueError(f"{path}: not exported by jaeger-marl export (no {METADATA_KEY!r} "
                             f"metadata, or inputs/outputs {names} instead of {(INPUTS, OUTPUTS)})")
        try:
            self.metadata = json.loads(meta[METADATA_KEY])
            missing = sorted(set(REQUIRED_METADATA).difference(self.metadata))
        except (json.JSONDecodeError, TypeError, AttributeError):
            missing = list(REQUIRED_METADATA)
        if missing:
            raise ValueError(f"{path}: its {METADATA_KEY!r} metadata lacks {missing} (not written by "
                             "jaeger-marl export, or changed since)")
        self.robot = self.metadata["robot"]
        self.joint_names = tuple(self.metadata["joint_names"])
        self.default_pose = np.asarray(self.metadata["default_pose"])
        self.action_scale = float(self.metadata["action_scale"])
        self._widths = {"upper_obs": self.metadata["upper_width"], "lower_obs": self.metadata["lower_width"]}
        self.reset()

    def reset(self) -> None:
        """A new episode: no valid memory slot."""
        length, blocks, width = self.metadata["memory_shape"]
        self._feeds = {"memory": np.zeros((1, length, blocks, width), dtype=np.float32),
                       "memory_valid": np.zeros((1, length), dtype=bool)}

    def act(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """Actions within the bounds (robot joint order) from the two agents' observation windows."""
        for name, value in (("upper_obs", upper_obs), ("lower_obs", lower_obs)):
            self._feeds[name] = self._window(name, value, ())[None]
        actions, self._feeds["memory"], self._feeds["memory_valid"] = self._session.run(OUTPUTS, self._feeds)
        return actions[0]

    def run(self, upper_obs: np.ndarray, lower_obs: np.ndarray, memory: np.ndarray,
            memory_valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A batch of B robots, the memory explicit: windows [B, U] and [B, L], memory
        [B, M, blocks, D] and its validity [B, M] (zeros and False at an episode start) ->
        (actions [B, ndof], memory', validity'). Keeps nothing."""
        if np.ndim(upper_obs) != 2:
            raise ValueError(f"upper_obs: run takes a batch [B, {self._widths['upper_obs']}], "
                             f"got shape {np.shape(upper_obs)}; act takes one robot's window")
        batch = np.shape(upper_obs)[:1]
        feeds = {name: self._window(name, value, batch)
                 for name, value in (("upper_obs", upper_obs), ("lower_obs", lower_obs))}
        shape = (*batch, *self.metadata["memory_shape"])
        feeds["memory"] = checked_window("memory", memory, shape)
        valid = np.asarray(memory_valid)
        if valid.shape != shape[:2]:
            raise ValueError(f"memory_valid: expected shape {shape[:2]}, got {valid.shape}")
        if not np.isin(valid, (0, 1)).all():
            raise ValueError("memory_valid: expected booleans (or 0 and 1)")
        feeds["memory_valid"] = valid.astype(bool)
        return tuple(self._session.run(OUTPUTS, feeds))

    def _window(self, name: str, value, batch: tuple[int, ...]) -> np.ndarray:
        return checked_window(name, value, (*batch, self._widths[name]))

    def targets(self, upper_obs: np.ndarray, lower_obs: np.ndarray) -> np.ndarray:
        """PD position targets (rad): default pose + action_scale * action."""
        return self.default_pose + self.action_scale * self.act(upper_obs, lower_obs)


def checked_window(name: str, value, shape: tuple) -> np.ndarray:
    """``value`` (an observation window or a memory) as float32 of ``shape`` (``None`` entries:
    any size), finite, or a ValueError naming it: one NaN would otherwise enter the transformer's
    memory and the next 15 steps' actions."""
    try:
        array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not an array of numbers") from None
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return array
