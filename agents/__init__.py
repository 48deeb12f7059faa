"""Learning side (``jaeger_marl.agents``): GTrXL / MLP actors, the centralised critic, the MAPPO
loss, the TorchRL trainer and its hooks. Needs the ``[train]`` extra; submodules load lazily."""

import importlib

__all__ = ["config", "networks", "policy", "mappo", "hooks", "trainer", "evaluate", "checkpoint"]


def __getattr__(name):
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
