"""The ground's height by MuJoCo's own rays: an oracle for the tests, independent of BatchSim's
reading of the terrain."""

from __future__ import annotations

import mujoco
import numpy as np


def ground_below(model: mujoco.MjModel, points: np.ndarray) -> np.ndarray:
    """[..., 2 or 3] points -> [...] the height of the scene's ground under each (x, y): a ray cast
    down from z = 1 with the robot moved out of its way, which must hit the ground geom."""
    data = mujoco.MjData(model)
    data.qpos[2] = -10.0
    mujoco.mj_forward(model, data)
    ground, hit, down = model.geom("ground").id, np.zeros(1, np.int32), np.array([0.0, 0.0, -1.0])
    points = np.asarray(points, dtype=float)
    heights = []
    for x, y in points.reshape(-1, points.shape[-1])[:, :2]:
        distance = mujoco.mj_ray(model, data, np.array([x, y, 1.0]), down, None, 1, -1, hit)
        assert hit[0] == ground, f"the ray at ({x}, {y}) missed the ground"
        heights.append(1.0 - distance)
    return np.array(heights).reshape(points.shape[:-1])
