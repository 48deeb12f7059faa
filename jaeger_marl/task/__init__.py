"""The task core: commands, references, observations, rewards, terminations, batched over worlds."""

from .config import MODES, TaskConfig
from .core import WbcTask
from .motion_library import Clip, MotionLibrary
from .procedural import procedural_library
from .rewards import REWARD_NAMES, REWARD_TERMS

__all__ = ["MODES", "TaskConfig", "WbcTask", "Clip", "MotionLibrary", "procedural_library",
           "REWARD_NAMES", "REWARD_TERMS"]
