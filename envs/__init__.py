"""Environment front-ends (``jaeger_marl.envs``): PettingZoo, TorchRL and Gymnasium views."""
