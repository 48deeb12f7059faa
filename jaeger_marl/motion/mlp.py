"""The MLP retargeter: a 3-layer MLP from pose features to robot joint angles (JAEGER §3.1).

Input: :func:`~jaeger_marl.motion.features.pose_features` of the robot-sized keypoints (pelvis-
relative, heading frame). Output: joint angles (clipped to the limits) and, so whole clips can be
written, the root orientation relative to the heading frame as a 6D rotation (Zhou et al. 2019)
and, optionally, the root position relative to the pelvis target in the heading frame (m). The IK
teacher moves the root off the pelvis target when that fits the other keypoints better (about 1 cm
horizontally, depending on the pose); pinning the teacher's root there raised its keypoint error
by ~9 % on the held-out 2000-frame clip (H1), so the MLP predicts the offset too.
The weights file is a plain ``.npz`` (numpy only at inference; torch only to train) holding the
layers, the input/output normalisation, the robot's joint names and limits, the keypoint names
and a JSON ``info`` string (how it was trained). Saving is atomic.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from ..npz import open_npz
from ..robots.robot import Robot
from .features import heading_rotation, pose_features
from .keypoints import Keypoint
from .poses import RobotPoses
from .rotations import orthonormal_frame

ACTIVATIONS = ("silu", "relu")
ROOT_DIM = 6
OFFSET_DIM = 3  # optional root offset outputs, after the 6D root (files without it still load)
LIMIT_ARRAYS = ("joint_lower", "joint_upper")
_ARRAYS = ("w0", "b0", "w1", "b1", "w2", "b2", "in_mean", "in_std", "out_mean", "out_std", *LIMIT_ARRAYS)


def activation(name: str, x: np.ndarray) -> np.ndarray:
    """SiLU or ReLU on numpy arrays; SiLU as x (1 + tanh(x / 2)) / 2, which cannot overflow."""
    if name == "relu":
        return np.maximum(x, 0.0)
    return 0.5 * x * (1.0 + np.tanh(0.5 * x))


@dataclass(frozen=True)
class MLPRetargeter:
    """Trained weights plus everything needed to use them; see the module docstring."""

    robot: str
    joint_names: tuple[str, ...]
    keypoint_names: tuple[str, ...]
    activation: str
    weights: tuple[np.ndarray, ...]  # (w0, b0, w1, b1, w2, b2); w: (out, in), float32
    # outputs: ndof joint angles, 6D root rotation, then (optional) 3 root offset
    in_mean: np.ndarray
    in_std: np.ndarray
    out_mean: np.ndarray
    out_std: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        arrays = (*self.weights, self.in_mean, self.in_std, self.out_mean, self.out_std,
                  self.joint_lower, self.joint_upper)
        if any(np.asarray(a).dtype.kind not in "fiu" for a in arrays):
            raise ValueError("MLP weights, normalisation and joint limits must be real numbers")
        if [np.ndim(a) for a in self.weights] != [2, 1, 2, 1, 2, 1]:
            raise ValueError(f"MLP layers must be (matrix, bias vector) pairs, got shapes "
                             f"{[np.shape(a) for a in self.weights]}")
        w0, b0, w1, b1, w2, b2 = self.weights
        n_in, n_out = 3 * (len(self.keypoint_names) - 1), len(self.joint_names) + ROOT_DIM
        if len(w2) == n_out + OFFSET_DIM:
            n_out += OFFSET_DIM
        shapes_ok = (w0.shape[1] == n_in and w1.shape == (w0.shape[0], w0.shape[0])
                     and w2.shape == (n_out, w1.shape[0]) and b0.shape == (w0.shape[0],)
                     and b1.shape == (w1.shape[0],) and b2.shape == (n_out,)
                     and self.in_mean.shape == self.in_std.shape == (n_in,)
                     and self.out_mean.shape == self.out_std.shape == (n_out,)
                     and self.joint_lower.shape == self.joint_upper.shape == (len(self.joint_names),))
        if not shapes_ok:
            raise ValueError(f"MLP weights do not fit {n_in} inputs / {n_out} outputs "
                             f"(layers {[w.shape for w in self.weights]})")
        if (not all(np.isfinite(a).all() for a in arrays) or (self.in_std <= 0).any()
                or (self.out_std <= 0).any() or (self.joint_lower > self.joint_upper).any()):
            raise ValueError("MLP weights, normalisation or joint limits contain NaN/inf, a "
                             "non-positive std or a lower limit above its upper one")

    @property
    def num_dof(self) -> int:
        return len(self.joint_names)

    @property
    def has_root_offset(self) -> bool:
        """Whether the network also predicts the root position relative to the pelvis target."""
        return len(self.out_mean) == self.num_dof + ROOT_DIM + OFFSET_DIM

    # ------------------------------------------------------------------ batched inference
    def predict_all(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, F) features -> joint angles (N, ndof) within limits, root 6D in the heading frame
        (N, 6), root offset from the pelvis target in the heading frame (N, 3; zeros when the
        weights have no offset outputs)."""
        w0, b0, w1, b1, w2, b2 = self.weights
        x = ((features - self.in_mean) / self.in_std).astype(np.float32)
        h = activation(self.activation, x @ w0.T + b0)
        h = activation(self.activation, h @ w1.T + b1)
        y = ((h @ w2.T + b2) * self.out_std + self.out_mean).astype(np.float64)
        n, r = self.num_dof, self.num_dof + ROOT_DIM
        dof = np.clip(y[:, :n], self.joint_lower, self.joint_upper)
        offset = y[:, r:r + OFFSET_DIM] if self.has_root_offset else np.zeros((len(y), OFFSET_DIM))
        return dof, y[:, n:r], offset

    def predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, F) features -> joint angles (N, ndof) within limits, root 6D in the heading frame (N, 6)."""
        return self.predict_all(features)[:2]

    def check_keypoints(self, keypoints: tuple[Keypoint, ...]) -> None:
        names = tuple(k.name for k in keypoints)
        if names != self.keypoint_names:
            missing = [n for n in self.keypoint_names if n not in names]
            raise ValueError(f"the MLP was trained on keypoints {list(self.keypoint_names)}; this motion "
                             f"gives {list(names)} (missing {missing})")

    def poses(self, targets: np.ndarray, keypoints: tuple[Keypoint, ...]) -> RobotPoses:
        """Pipeline method: joints from the MLP, root at the pelvis target plus the predicted
        offset (if the weights have one), orientation relative to the hips' heading."""
        self.check_keypoints(keypoints)
        dof, root6, offset = self.predict_all(pose_features(targets, keypoints))
        heading = heading_rotation(targets, keypoints)
        # 6D -> matrix: Gram-Schmidt on the two columns, as fk.rotation_6d_to_matrix in training
        rot = heading @ orthonormal_frame(root6[:, :3], root6[:, 3:], "xy")
        return RobotPoses(dof, targets[:, 0] + np.einsum("tij,tj->ti", heading, offset), rot)

    def check_robot(self, robot: Robot) -> None:
        """The weights' robot, joints and limits are ``robot``'s (the limits clip every output)."""
        if self.robot != robot.name or tuple(robot.joint_names) != self.joint_names:
            raise ValueError(f"MLP weights are for robot {self.robot!r} ({self.num_dof} joints), "
                             f"not {robot.name!r} ({robot.num_dof} joints)")
        if not (np.allclose(self.joint_lower, robot.joint_range[:, 0], rtol=0, atol=1e-9)
                and np.allclose(self.joint_upper, robot.joint_range[:, 1], rtol=0, atol=1e-9)):
            raise ValueError(f"MLP weights' joint limits differ from robot {robot.name!r}'s")

    # ------------------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        """Write atomically (temp file + rename): a crash never leaves a half-written file."""
        arrays = dict(zip(_ARRAYS, (*self.weights, self.in_mean, self.in_std, self.out_mean,
                                    self.out_std, self.joint_lower, self.joint_upper)))
        # the network in float32; the limits exactly as the robot's, so clipped angles stay inside them
        arrays = {k: np.asarray(v, dtype=np.float64 if k in LIMIT_ARRAYS else np.float32)
                  for k, v in arrays.items()}
        with atomic_write(path) as f:
            np.savez_compressed(f, robot=np.array(self.robot), joint_names=np.array(self.joint_names),
                                keypoint_names=np.array(self.keypoint_names),
                                activation=np.array(self.activation),
                                info=np.array(json.dumps(self.info)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "MLPRetargeter":
        """Read a weights file; errors name the file and the field."""
        path = Path(path)
        fields = ("robot", "joint_names", "keypoint_names", "activation", "info") + _ARRAYS
        with open_npz(path, "MLP weights file", fields) as data:
            d = {k: data[k] for k in _ARRAYS}
            robot, activation, info = data.name("robot"), data.name("activation"), data.name("info")
            joint_names, keypoint_names = data.names("joint_names"), data.names("keypoint_names")
        try:
            return cls(robot, joint_names, keypoint_names, activation, tuple(d[k] for k in _ARRAYS[:6]),
                       *(d[k] for k in _ARRAYS[6:]), info=json.loads(info))
        except (ValueError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: {exc}") from exc


WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def default_weights_path(robot_name: str) -> Path:
    return WEIGHTS_DIR / f"mlp_{robot_name}.npz"


def load_default(robot_name: str) -> MLPRetargeter:
    """The MLP shipped with the package for ``robot_name`` (trained by ``jaeger-marl train-retargeter``)."""
    path = default_weights_path(robot_name)
    if not path.is_file():
        raise FileNotFoundError(f"no shipped MLP weights for robot {robot_name!r} ({path}); train one "
                                f"with `jaeger-marl train-retargeter --robot {robot_name} --out FILE`")
    return MLPRetargeter.load(path)
