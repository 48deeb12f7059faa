"""A robot on the ground: flat plane or a seeded rough heightfield, plus foot contact sensors."""

from __future__ import annotations

import mujoco
import numpy as np

from ..robots.builder import GROUND_CONAFFINITY, GROUND_CONTYPE, add_foot_contact_sensors
from ..robots.robot import Robot

TERRAINS = ("flat", "rough")
GROUND = "ground"


def rough_heights(n: int, half_extent: float, rng: np.random.Generator, flat_radius: float = 1.0) -> np.ndarray:
    """(n, n) smoothed uniform noise in [0, 1] (scaled by the hfield's z size) for a square
    heightfield of ``half_extent``, flat within ``flat_radius`` of the spawn (the origin)."""
    noise = rng.uniform(0.0, 1.0, size=(n, n))
    kernel = np.ones(3) / 3.0  # 3x3 box blur: bumps of ~3 cells instead of single-cell spikes
    noise = np.apply_along_axis(np.convolve, 0, noise, kernel, mode="same")
    noise = np.apply_along_axis(np.convolve, 1, noise, kernel, mode="same")
    noise = (noise - noise.min()) / max(np.ptp(noise), 1e-9)
    # MuJoCo spreads the n vertices over the whole extent, edge to edge (rows along y)...
    coords = np.linspace(-half_extent, half_extent, n)
    y, x = np.meshgrid(coords, coords, indexing="ij")
    # ...and interpolates between them: the ring one cell beyond the radius stays flat too.
    noise[np.hypot(x, y) < flat_radius + np.sqrt(2) * (coords[1] - coords[0])] = 0.0
    return noise


def ground_grid(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ground of a scene as (heights [nrow, ncol] in m, centre (x, y, z), half extents (x, y)):
    a heightfield's own vertices (rows along y), or, for the plane, a flat 2 x 2 grid."""
    geom = model.geom(GROUND)
    centre = np.array(geom.pos, dtype=float)
    if int(geom.type[0]) == int(mujoco.mjtGeom.mjGEOM_PLANE):
        return np.zeros((2, 2)), centre, np.ones(2)
    h = int(geom.dataid[0])
    nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
    adr = int(model.hfield_adr[h])
    heights = model.hfield_data[adr:adr + nrow * ncol].reshape(nrow, ncol) * model.hfield_size[h, 2]
    return heights.astype(float), centre, np.array(model.hfield_size[h, :2], dtype=float)


def build_scene(robot: Robot, terrain: str = "flat", *, seed: int = 0,
                rough_amplitude: float = 0.05, half_extent: float = 25.0) -> mujoco.MjModel:
    """Compile the robot standing on ``terrain`` ("flat" plane, or "rough" heightfield)."""
    if terrain not in TERRAINS:
        raise ValueError(f"unknown terrain {terrain!r}; choose one of {TERRAINS}")
    spec = robot.spec()
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.2, 0.3, 0.4],
                     rgb2=[0.1, 0.2, 0.3], width=300, height=300)
    spec.add_material(name="grid", textures=["", "grid"], texrepeat=[8, 8], reflectance=0.1)
    ground = dict(name=GROUND, contype=GROUND_CONTYPE, conaffinity=GROUND_CONAFFINITY,
                  material="grid", friction=[1.0, 0.005, 0.0001])
    if terrain == "flat":
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], **ground)
    else:
        cell = 0.1
        n = int(2 * half_extent / cell)
        heights = rough_heights(n, half_extent, np.random.default_rng(seed))
        spec.add_hfield(name="terrain", nrow=n, ncol=n, size=[half_extent, half_extent,
                                                               rough_amplitude, 0.1],
                        userdata=heights.ravel().tolist())
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain", **ground)
    add_foot_contact_sensors(spec, robot.feet, GROUND)
    return spec.compile()
