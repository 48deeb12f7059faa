"""Differentiable forward kinematics of any :class:`Robot`, read from its compiled MjModel.

One generic implementation: the kinematic tree, body offsets (``body_pos``/``body_quat``), hinge
axes and anchors (``jnt_axis``/``jnt_pos``) come from MuJoCo, so H1, H1-2 or a user's MJCF robot
all work and agree with ``mj_kinematics``. Bodies are processed level by level (all bodies at the
same tree depth in one batched step), so a pass costs ~depth torch ops, not ~#bodies.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..robots.robot import Robot
from ._torch import require_torch

torch = require_torch()


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class RobotKinematics:
    """Body poses (and points on bodies) from root pose + joint angles, batched, with autograd.

    ``dof_pos`` columns follow ``robot.joint_names``. Only hinge joints below a free-floating root
    are supported (both built-in robots); anything else raises a ValueError naming the joint.
    """

    def __init__(self, robot: Robot, dtype=torch.float32):
        model = robot.spec().compile()
        self.robot = robot
        self.dtype = dtype
        self.body_names = tuple(model.body(i).name for i in range(model.nbody))
        root = model.body(robot.base_name).id
        if model.body_parentid[root] != 0:
            raise ValueError(f"robot {robot.name!r}: base {robot.base_name!r} is not a child of the world")
        dof_col = {model.joint(n).id: k for k, n in enumerate(robot.joint_names)}
        angle_col = np.full(model.nbody, robot.num_dof)  # column num_dof = a constant 0 angle
        axis = np.zeros((model.nbody, 3))
        anchor = np.zeros((model.nbody, 3))
        for b in range(1, model.nbody):
            joints = range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
            for j in joints:
                kind = model.jnt_type[j]
                if b == root and kind == mujoco.mjtJoint.mjJNT_FREE:
                    continue
                if kind != mujoco.mjtJoint.mjJNT_HINGE or len(joints) > 1:
                    raise ValueError(f"robot {robot.name!r}: joint {model.joint(j).name!r} on body "
                                     f"{self.body_names[b]!r} is not a lone hinge; unsupported")
                if j not in dof_col:
                    raise ValueError(f"robot {robot.name!r}: joint {model.joint(j).name!r} is not in "
                                     f"robot.joint_names")
                angle_col[b], axis[b], anchor[b] = dof_col[j], model.jnt_axis[j], model.jnt_pos[j]
            if b != root and model.body_parentid[b] == 0:
                raise ValueError(f"robot {robot.name!r}: body {self.body_names[b]!r} hangs from the "
                                 f"world; only one floating base is supported")
        depth = np.zeros(model.nbody, dtype=np.int64)
        for b in range(1, model.nbody):  # MuJoCo orders parents before children
            depth[b] = depth[model.body_parentid[b]] + 1
        order = [b for d in range(1, depth.max() + 1) for b in np.flatnonzero(depth == d)]
        slot = {b: k for k, b in enumerate(order)}  # position of each body in the output stack
        within = {b: k for d in range(1, depth.max() + 1)  # position inside its own level
                  for k, b in enumerate(np.flatnonzero(depth == d))}
        self._order = np.array(order)
        self._slot_of_body = np.array([slot.get(b, -1) for b in range(model.nbody)])
        rot_local = np.array([self._quat_mat(model.body_quat[b]) for b in range(model.nbody)])
        as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)
        self._levels = []
        for d in range(2, depth.max() + 1):
            bodies = np.flatnonzero(depth == d)
            k = np.array([_skew(axis[b]) for b in bodies])
            r = rot_local[bodies]
            self._levels.append(dict(
                parent=torch.as_tensor([within[model.body_parentid[b]] for b in bodies]),
                angle=torch.as_tensor(angle_col[bodies]),
                rot=as_t(r), rot_k=as_t(r @ k), rot_k2=as_t(r @ k @ k),
                # body origin in the parent frame: pos + R_local (anchor - R_hinge anchor)
                pos=as_t(model.body_pos[bodies] + np.einsum("bij,bj->bi", r, anchor[bodies])),
                # hinges whose axis passes through the body origin (all of H1/H1-2) skip the anchor term
                anchor=as_t(anchor[bodies]) if np.any(anchor[bodies]) else None,
            ))

    @staticmethod
    def _quat_mat(q) -> np.ndarray:
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
        return m.reshape(3, 3)

    def body_index(self, name: str) -> int:
        """Index of a body in the outputs of :meth:`forward` (its slot in the level-wise stack)."""
        if name not in self.body_names or self._slot_of_body[self.body_names.index(name)] < 0:
            raise ValueError(f"robot {self.robot.name!r} has no body {name!r}")
        return int(self._slot_of_body[self.body_names.index(name)])

    @property
    def stacked_body_names(self) -> tuple[str, ...]:
        """Body names in the order :meth:`forward` returns them."""
        return tuple(self.body_names[b] for b in self._order)

    def forward(self, root_pos, root_rot, dof_pos):
        """World positions (B, nb, 3) and rotations (B, nb, 3, 3) of all bodies (world body excluded).

        ``root_pos`` (B, 3), ``root_rot`` (B, 3, 3), ``dof_pos`` (B, ndof) as tensors.
        """
        batch = dof_pos.shape[0]
        angles = torch.cat([dof_pos, dof_pos.new_zeros(batch, 1)], dim=1)
        pos, rot = [root_pos[:, None]], [root_rot[:, None]]
        for lv in self._levels:  # a level's parents all sit in the level before it
            theta = angles[:, lv["angle"]]
            s, c1 = torch.sin(theta)[..., None, None], (1.0 - torch.cos(theta))[..., None, None]
            local = lv["rot"] + s * lv["rot_k"] + c1 * lv["rot_k2"]  # R_local R_hinge(theta)
            offset = lv["pos"] if lv["anchor"] is None else lv["pos"] - _matvec(local, lv["anchor"])
            parent_rot, parent_pos = rot[-1][:, lv["parent"]], pos[-1][:, lv["parent"]]
            pos.append(parent_pos + _matvec(parent_rot, offset))
            rot.append(parent_rot @ local)
        return torch.cat(pos, dim=1), torch.cat(rot, dim=1)

    def points(self, root_pos, root_rot, dof_pos, body_idx, offsets):
        """World positions (B, P, 3) of points fixed on bodies: ``offsets`` (P, 3) in body frames."""
        pos, rot = self.forward(root_pos, root_rot, dof_pos)
        return pos[:, body_idx] + _matvec(rot[:, body_idx], offsets)


def _matvec(mat, vec):
    """(..., 3, 3) @ (..., 3) by broadcasting; faster than batched 3x3 GEMMs on CPU."""
    return (mat * vec[..., None, :]).sum(-1)


def rotation_6d_to_matrix(x):
    """(..., 6) -> (..., 3, 3): Gram-Schmidt on two columns (Zhou et al. 2019, continuous in 6D)."""
    a, b = x[..., :3], x[..., 3:]
    c0 = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([c0, c1, torch.linalg.cross(c0, c1)], dim=-1)


def matrix_to_rotation_6d(rot):
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)
