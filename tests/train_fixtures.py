"""A tiny training configuration shared by the learning-side tests: the smallest networks and
batches that still exercise every code path (seconds per run on two cores)."""

from __future__ import annotations

from jaeger_marl.agents.config import TrainConfig, load_config

TINY = ["model.embed_dim=16", "model.num_heads=2", "model.hidden_size=16",
        "model.upper_hidden=[32, 16]", "model.critic_hidden=[32, 16]",
        "run.num_worlds=4", "ppo.frames_per_batch=64", "run.eval_episodes=2", "run.eval_seconds=0.5"]


def tiny_config(*extra: str, recipe: str = "rl") -> TrainConfig:
    return load_config("quick", [*TINY, *extra], recipe=recipe)
