"""Robot models: Unitree H1 (19 DoF) and H1-2 (21 DoF) from declarative tables, or any MJCF.

>>> from jaeger_marl.robots import get_robot
>>> get_robot("h1").num_dof
19
"""

from __future__ import annotations

from functools import lru_cache

from .builder import from_table
from .mjcf import from_mjcf, load_mjcf_without_meshes
from .robot import Robot

__all__ = ["Robot", "get_robot", "from_mjcf", "load_mjcf_without_meshes", "ROBOT_NAMES"]

ROBOT_NAMES = ("h1", "h1_2")


@lru_cache(maxsize=None)
def get_robot(name: str) -> Robot:
    """One of the built-in robots by name: ``"h1"`` or ``"h1_2"``."""
    if name == "h1":
        from .h1 import H1 as table
    elif name == "h1_2":
        from .h1_2 import H1_2 as table
    else:
        raise ValueError(f"unknown robot {name!r}; choose one of {ROBOT_NAMES}")
    return from_table(table)
