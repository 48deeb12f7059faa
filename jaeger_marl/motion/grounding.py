"""Ground contact: robot foot geometry, and the per-frame height fix after retargeting.

The fix moves the root vertically, frame by frame, so the robot's lowest foot point sits exactly
at the human's foot clearance: on the floor (z = 0) whenever the human foot is planted, never
below it, and lifted by the human's clearance above the contact tolerance when both feet are off
the ground (jumps), so the lift grows from 0 with no jump at the tolerance.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..robots.robot import Robot
from .human import HumanMotion
from .filters import FOOT_JOINTS
from .poses import MjPoser

CONTACT_TOLERANCE = 0.03  # m of human foot clearance still counted as "on the floor"


class FootGeometry:
    """Lowest point of the robot's feet (collision capsules, spheres, boxes) for given poses."""

    def __init__(self, robot: Robot):
        self.poser = MjPoser(robot)
        model = self.poser.model
        feet = [model.body(f).id for f in robot.feet]
        self.geoms = np.flatnonzero(np.isin(model.geom_bodyid, feet))
        supported = {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE),
                     int(mujoco.mjtGeom.mjGEOM_BOX)}
        odd = [model.geom(g).name for g in self.geoms if int(model.geom_type[g]) not in supported]
        if odd or not len(self.geoms):
            raise ValueError(f"robot {robot.name!r}: foot geoms must be capsules, spheres or boxes "
                             f"(unsupported: {odd or 'no foot geoms'})")
        self._kind = model.geom_type[self.geoms]
        self._size = model.geom_size[self.geoms]

    def lowest(self, root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray) -> np.ndarray:
        """(T,) world z of the lowest foot point for each frame."""
        out = np.empty(len(dof_pos))
        data = self.poser.data
        sphere, capsule = int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        for t in self.poser.each_frame(root_pos, root_quat, dof_pos):
            centre_z = data.geom_xpos[self.geoms, 2]
            up = np.abs(data.geom_xmat[self.geoms].reshape(-1, 3, 3)[:, 2])  # |world z| of local axes
            reach = np.where(self._kind == sphere, self._size[:, 0],
                             np.where(self._kind == capsule, up[:, 2] * self._size[:, 1] + self._size[:, 0],
                                      (up * self._size).sum(-1)))  # box: half-extents projected
            out[t] = (centre_z - reach).min()
        return out


def human_foot_clearance(motion: HumanMotion, scale: float) -> np.ndarray:
    """(T,) how far the human's lowest foot joint is above its planted height, scaled to the robot.

    A joint's planted height is its 5th-percentile z over the clip; clearance below
    ``CONTACT_TOLERANCE`` counts as contact (0).
    """
    feet = [motion.index(n) for n in FOOT_JOINTS if n in motion.joint_names]
    z = motion.positions[:, feet, 2]
    lift = (z - np.percentile(z, 5, axis=0)).min(axis=1)
    return np.where(lift < CONTACT_TOLERANCE, 0.0, lift - CONTACT_TOLERANCE) * scale


def ground_contact_fix(feet: FootGeometry, root_pos: np.ndarray, root_quat: np.ndarray,
                       dof_pos: np.ndarray, clearance: np.ndarray) -> np.ndarray:
    """Root positions shifted in z so the lowest foot point is at ``clearance`` in every frame."""
    fixed = root_pos.copy()
    fixed[:, 2] += clearance - feet.lowest(root_pos, root_quat, dof_pos)
    return fixed
