"""Print the markdown tables of docs/training.md from the code, so the docs cannot drift from it.

    python docs/gen_training_tables.py                              # print every block
    python docs/gen_training_tables.py --update docs/training.md    # rewrite the blocks in place

Blocks: run (the ``run.*`` settings: each default from ``RunConfig``, each preset's value from
its TOML file through ``load_config``). Only the meanings are written here, and their keys are
checked against the dataclass.
"""

from __future__ import annotations

import sys
from dataclasses import fields

import generated_blocks

from jaeger_marl.agents.config import RunConfig, available_presets, load_config

RUN_TEXT = {
    "robot": "`h1` or `h1_2` (`jaeger-marl train --robot`)",
    "mode": "`root` or `pose` (`--mode`)",
    "num_worlds": "worlds stepped together by the collector",
    "total_frames": "training budget in env frames (worlds × policy steps)",
    "seed": "seeds the networks, the env and the minibatches; the evaluation uses seed + 1000",
    "device": "`cpu` or `cuda`: env outputs, networks and losses (the physics stays on the CPU)",
    "run_dir": "folder under which a run without `--run-dir` gets its own",
    "name": "the run's folder name; empty: robot-mode-recipe-preset-seed",
    "checkpoint_every_frames": "frames between checkpoints (`checkpoints/last.pt`; one is also "
                               "written at the end)",
    "max_minutes": "stop with a checkpoint after this much wall time; 0 = no limit",
    "eval_episodes": "robots in the evaluation a training run ends with",
    "eval_seconds": "length of each evaluation episode (s)",
    "torch_threads": "torch threads while collecting (one: torch's spinning workers slow MuJoCo's pool)",
    "update_threads": "torch threads during the PPO update, when the physics is idle; 0 = every usable core",
}


def _shown(value) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10_000:
        return f"{value:,}"
    return repr(value) if isinstance(value, str) else f"{value:g}" if isinstance(value, float) else str(value)


def run_block() -> str:
    names = [f.name for f in fields(RunConfig)]
    if set(names) != set(RUN_TEXT):
        raise SystemExit(f"RunConfig fields changed: code {names}, documented {sorted(RUN_TEXT)}")
    presets = available_presets()
    resolved = {p: load_config(p).run for p in presets}
    header = ["setting", "default", *(f"`{p}`" for p in presets), "meaning"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for f in fields(RunConfig):
        default = getattr(RunConfig(), f.name)
        cells = [_shown(getattr(resolved[p], f.name)) for p in presets]
        cells = [c if c != _shown(default) else "" for c in cells]  # blank: the preset keeps the default
        lines.append("| " + " | ".join([f"`run.{f.name}`", f"`{_shown(default)}`", *cells,
                                         RUN_TEXT[f.name]]) + " |")
    return "\n".join(lines)


BLOCKS = {"run": run_block}


def render(name: str) -> str:
    return BLOCKS[name]()


if __name__ == "__main__":
    raise SystemExit(generated_blocks.main(sys.argv[1:], "gen_training_tables.py", list(BLOCKS), render))
