"""Frame-by-frame MLP retargeting for teleoperation: one human frame in, robot joints out.

Everything that does not change between frames is folded in advance: the subject's stage-1 fit
becomes one (K-1, J) matrix giving pelvis-relative robot-sized keypoints straight from the raw
joints; the input normalisation is folded into the first layer and the output de-normalisation
into the last one. A call then costs three small mat-vecs, two activations and a 2-D rotation,
all written into preallocated buffers (no allocation per call).
"""

from __future__ import annotations

import math

import numpy as np

from .mlp import MLPRetargeter
from .scaling import SkeletonFit


class StreamingRetargeter:
    """``retargeter(joints)`` with ``joints`` (J, 3) in ``fit.joint_names`` order -> (ndof,) angles.

    The returned array is an internal buffer, overwritten by the next call; copy it to keep it.
    """

    def __init__(self, mlp: MLPRetargeter, fit: SkeletonFit):
        if fit.robot != mlp.robot:  # H1 and H1-2 share keypoint names: only this tells them apart
            raise ValueError(f"the skeleton fit sizes the subject to {fit.robot!r}, the MLP weights "
                             f"are for {mlp.robot!r}")
        names = tuple(k.name for k in fit.keypoints)
        if names != mlp.keypoint_names:
            raise ValueError(f"skeleton fit keypoints {list(names)} differ from the MLP's "
                             f"{list(mlp.keypoint_names)}")
        self.joint_names = fit.joint_names
        f64 = np.float64
        self._rel = np.ascontiguousarray(fit.matrix[1:] - fit.matrix[:1], dtype=f64)  # (K-1, J)
        self._left, self._right = names.index("left_hip") - 1, names.index("right_hip") - 1
        w0, b0, w1, b1, w2, b2 = (np.asarray(a, dtype=f64) for a in mlp.weights)
        inv = 1.0 / mlp.in_std.astype(f64)
        self._w0 = np.ascontiguousarray(w0 * inv)
        self._b0 = b0 - self._w0 @ mlp.in_mean.astype(f64)
        self._w1, self._b1 = np.ascontiguousarray(w1), b1
        n = mlp.num_dof
        std, mean = mlp.out_std[:n].astype(f64), mlp.out_mean[:n].astype(f64)
        self._w2 = np.ascontiguousarray(w2[:n] * std[:, None])
        self._b2 = b2[:n] * std + mean
        self._lower, self._upper = mlp.joint_lower.astype(f64), mlp.joint_upper.astype(f64)
        self._relu = mlp.activation == "relu"
        self._kp = np.empty((len(names) - 1, 3))
        self._heading = np.eye(3)  # transposed heading rotation, rewritten every call
        self._feat = np.empty((len(names) - 1, 3))
        self._flat = self._feat.reshape(-1)
        self._h0, self._h1 = np.empty(len(b0)), np.empty(len(b1))
        self._tmp0, self._tmp1 = np.empty(len(b0)), np.empty(len(b1))
        self._out = np.empty(n)

    def _activate(self, h: np.ndarray, tmp: np.ndarray) -> None:
        if self._relu:
            np.maximum(h, 0.0, out=h)
            return
        np.multiply(h, 0.5, out=h)  # silu(x) = x/2 (1 + tanh(x/2)), as MLPRetargeter.predict
        np.tanh(h, out=tmp)
        tmp += 1.0
        h *= tmp

    def __setstate__(self, state: dict) -> None:
        """A copy (pickle, deepcopy) gets its own features and their flat view of them: copied,
        the view would be a separate array that the call's writes to the features never reach."""
        self.__dict__.update(state)
        self._flat = self._feat.reshape(-1)

    def _refuse(self, joints: np.ndarray) -> None:
        bad = np.flatnonzero(~np.isfinite(joints).all(axis=1))
        names = [self.joint_names[j] for j in bad] if bad.size else "too large to combine"
        raise ValueError(f"joints: not finite ({names}); a tracking dropout must be handled before "
                         "retargeting, e.g. by holding the last good frame")

    def __call__(self, joints: np.ndarray) -> np.ndarray:
        kp, rot = self._kp, self._heading
        if np.shape(joints) != (self._rel.shape[1], 3):
            raise ValueError(f"joints: expected shape ({self._rel.shape[1]}, 3), the fit's joints "
                             f"{list(self.joint_names)} in that order; got {np.shape(joints)}")
        np.matmul(self._rel, joints, out=kp)
        left, right = kp[self._left].tolist(), kp[self._right].tolist()
        dx, dy = left[0] - right[0], left[1] - right[1]
        norm = (dx * dx + dy * dy) ** 0.5
        # heading = hip direction turned by -90 deg; hips on top of each other (a tracking dropout
        # at the origin) read as hip direction 0, as the batched path's arctan2(0, 0) does
        c, s = (dy / norm, -dx / norm) if norm > 1e-12 else (0.0, -1.0)
        rot[0, 0] = rot[1, 1] = c  # feat = kp @ Rz(-heading)^T: x' = c x + s y, y' = -s x + c y
        rot[1, 0], rot[0, 1] = s, -s
        np.matmul(kp, rot, out=self._feat)
        if not math.isfinite(self._flat @ self._flat):  # one dot product: NaN or inf anywhere shows
            self._refuse(joints)  # (np.clip below keeps NaN: it would reach the robot as a target)
        np.matmul(self._w0, self._flat, out=self._h0)
        self._h0 += self._b0
        self._activate(self._h0, self._tmp0)
        np.matmul(self._w1, self._h0, out=self._h1)
        self._h1 += self._b1
        self._activate(self._h1, self._tmp1)
        np.matmul(self._w2, self._h1, out=self._out)
        self._out += self._b2
        return np.clip(self._out, self._lower, self._upper, out=self._out)
