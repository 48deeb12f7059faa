"""Environment front-ends (``jaeger_marl.envs``), all thin views over :class:`jaeger_marl.task.WbcTask`.

- ``humanoid_wbc_v0``: PettingZoo ``ParallelEnv`` (and AEC via ``env()``), one world.
- ``torchrl_env.HumanoidWbcTorchEnv``: native batched TorchRL ``EnvBase`` (needs the ``[train]`` extra).
- ``gym_single.HumanoidWbcGymEnv``: Gymnasium single-agent view (one action vector for both agents).

Submodules load lazily, so importing this package needs no heavy dependency.
"""

import importlib

__all__ = ["humanoid_wbc_v0", "torchrl_env", "gym_single"]


def __getattr__(name):
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
