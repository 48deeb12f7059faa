"""Batched MuJoCo simulation: many worlds of one robot, substeps in C, domain randomisation."""

from .batch_sim import BatchSim
from .randomization import Randomization
from .scene import TERRAINS, build_scene

__all__ = ["BatchSim", "Randomization", "TERRAINS", "build_scene"]
