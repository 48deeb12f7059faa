"""Learning side (``jaeger_marl.agents``): actors, critic, MAPPO trainer and its hooks."""
