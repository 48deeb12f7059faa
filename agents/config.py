"""Training configuration: dataclasses whose defaults are the paper's values, named presets
(sizes and budgets, ``agents/presets/*.toml``) and recipes (what is trained and how,
``agents/recipes/*.toml``) in TOML, and ``--set section.key=value`` overrides from the CLI."""

from __future__ import annotations

import ast
import copy
import json
import math
import re
import tomllib
from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from jaeger_marl.atomic import atomic_write

PRESETS_DIR = Path(__file__).with_name("presets")
RECIPES_DIR = Path(__file__).with_name("recipes")


@dataclass
class ModelConfig:
    # "dual": MLP upper + transformer lower (JAEGER); "single": one transformer, whole body.
    architecture: str = "dual"
    # Lower body: Gated Transformer-XL (paper appendix, "Transformer Architecture Parameters").
    embed_dim: int = 384
    num_heads: int = 6
    num_blocks: int = 2
    memory_length: int = 15
    gru_bias: float = 0.0
    hidden_size: int = 128
    # Upper body: 3-layer MLP (unitree_rl_gym widths); critic: MLP on the critic state.
    upper_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    init_std: float = 0.5


@dataclass
class PPOConfig:
    # Paper appendix, "Hyperparameters for RL Controller".
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.01
    critic_coeff: float = 1.0
    max_grad_norm: float = 1.0
    num_epochs: int = 2
    num_minibatches: int = 4
    frames_per_batch: int = 4096


@dataclass
class CurriculumConfig:
    """JAEGER's training recipe (paper section 3.3), as an ordered subset of three stages:
    ``base`` (the lower body alone, upper body held at its default pose), ``init`` (supervised
    initialisation: upper actor by MSE to the reference, lower actor by KL to the frozen base
    policy, reference amplitude ``init_amplitude``), ``rl`` (PPO on both, full amplitude)."""

    stages: tuple[str, ...] = ("rl",)
    # Stage lengths as fractions of run.total_frames (the last stage takes what is left), so
    # recipes with the same total_frames have equal budgets.
    base_fraction: float = 0.3
    init_fraction: float = 0.1
    # Also leave the base stage once finished episodes last this long on average (s; 0 = off).
    base_until_episode_s: float = 0.0
    init_amplitude: float = 0.5
    mse_coeff: float = 1.0
    kl_coeff: float = 1.0


@dataclass
class RunConfig:
    robot: str = "h1"
    mode: str = "root"
    num_worlds: int = 64
    total_frames: int = 10_000_000
    seed: int = 0
    device: str = "cpu"
    run_dir: str = "runs"
    name: str = ""  # defaults to robot-mode-recipe-preset-seed
    checkpoint_every_frames: int = 500_000
    max_minutes: float = 0.0  # stop (with a checkpoint) after this much wall time; 0 = no limit
    eval_episodes: int = 16
    eval_seconds: float = 10.0
    # Torch threads while collecting: one by default, as its OpenMP workers spin between calls and
    # compete with MuJoCo's pool (benchmarks/results/training.md: collection frames/s, cpu preset,
    # torch on 1 vs 2 threads; wider networks, as in the paper preset, gain from more).
    torch_threads: int = 1
    # Torch threads during the PPO update, when the physics is idle (0 = every usable core).
    update_threads: int = 0


@dataclass
class TrainConfig:
    run: RunConfig = field(default_factory=RunConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    task: dict[str, Any] = field(default_factory=dict)  # TaskConfig overrides
    # A distilled student's task settings per mode (its teachers'), which `task` takes when the
    # student is evaluated in that mode; empty for a policy of one mode.
    mode_tasks: dict[str, dict[str, Any]] = field(default_factory=dict)
    preset: str = "paper"
    recipe: str = "rl"

    def in_mode(self, mode: str) -> None:
        """Switch to ``mode`` for evaluation, with that mode's task settings if it has its own."""
        self.run.mode = mode
        if mode in self.mode_tasks:
            self.task = dict(self.mode_tasks[mode])

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data, as ``config.json`` holds it (tuples become lists): a run's config
        compares equal to the one rebuilt from its ``config.json`` when it is resumed."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        if not isinstance(data, dict):
            raise ValueError(f"a config is a table of settings, got {type(data).__name__} {data!r:.60}")
        cfg = cls()
        apply(cfg, data)
        _check_mode_tasks(cfg)
        return cfg


def _check_mode_tasks(cfg: TrainConfig) -> None:
    """``mode_tasks`` is a table of tables, which ``apply``'s merge of a dict field cannot see."""
    for mode, task in cfg.mode_tasks.items():
        if not isinstance(task, dict):
            raise ValueError(f"mode_tasks.{mode}: expected a table of task settings, got {task!r}")


def write_config(cfg: TrainConfig, run_dir: Path) -> Path:
    """``run_dir/config.json``, written atomically: ``--resume`` and ``eval`` read it back."""
    path = Path(run_dir) / "config.json"
    with atomic_write(path) as f:
        f.write(json.dumps(cfg.to_dict(), indent=2).encode())
    return path


def read_config(path: Path) -> TrainConfig:
    """A run's ``config.json``, or an error naming the file."""
    try:
        data = json.loads(Path(path).read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable config.json ({exc})") from None
    try:
        return TrainConfig.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


WHOLE_NUMBER = re.compile(r"\s*[+-]?[0-9]+\s*")


def _default(cfg: Any, name: str) -> Any:
    """A dataclass field's default: the type a setting is read as (a tuple's elements too, however
    short the current value has become)."""
    f = next(f for f in fields(cfg) if f.name == name)
    return f.default if f.default is not MISSING else f.default_factory()


def _coerce(current: Any, value: Any, key: str) -> Any:
    """``value`` read as the type of ``current`` (a field's default), or a ValueError naming ``key``."""
    if isinstance(current, bool):
        if isinstance(value, str):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"{key}: expected true/false, got {value!r}")
            return value.lower() in ("true", "1")
        return bool(value)
    if isinstance(current, (int, float)):
        if isinstance(value, bool):  # JSON's true is not 1 world
            raise ValueError(f"{key}: expected a number, got {value!r}")
        if isinstance(current, int):  # exact, however large (a float would round a seed above 2**53)
            if isinstance(value, int):
                return value
            if isinstance(value, str) and WHOLE_NUMBER.fullmatch(value):
                return int(value)  # as --set and a hand-edited config.json give it
        try:
            number = float(value)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{key}: expected a number, got {value!r}") from None
        if isinstance(current, int):
            if not number.is_integer():  # 4.7 worlds, inf frames
                raise ValueError(f"{key}: expected a whole number, got {value!r}")
            return int(number)
        return number
    if isinstance(current, tuple):
        try:
            seq = ast.literal_eval(value) if isinstance(value, str) else value
        except (ValueError, SyntaxError, TypeError):  # TypeError: e.g. {[1]}, an unhashable set
            seq = None
        if not isinstance(seq, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        return tuple(_coerce(current[0], item, f"{key}[{i}]") for i, item in enumerate(seq))
    return value


def _merge(table: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Tables within tables merge key by key, as the config's own sections do: a preset's
    ``task.reward_weights`` keeps its other weights when one is overridden."""
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(table.get(key), dict):
            _merge(table[key], value)
        else:
            table[key] = copy.deepcopy(value)  # later merges must not edit the caller's tables


def apply(cfg: TrainConfig, data: dict[str, Any], prefix: str = "") -> None:
    """Merge nested ``data`` into ``cfg``; unknown keys raise naming the key and the valid ones."""
    valid = {f.name for f in fields(cfg)}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in valid:
            raise ValueError(f"unknown config key {path!r}; valid keys here: {sorted(valid)}")
        current = getattr(cfg, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"{path}: expected a table of settings, got {value!r}")
            apply(current, value, prefix=f"{path}.")
        elif isinstance(current, dict):
            if not isinstance(value, dict):
                raise ValueError(f"{path}: expected a table of settings, got {value!r}")
            _merge(current, value)
        else:
            setattr(cfg, key, _coerce(_default(cfg, key), value, path))


def parse_override(text: str) -> dict[str, Any]:
    """``"ppo.lr=3e-4"`` -> ``{"ppo": {"lr": "3e-4"}}``; task and mode_tasks values are parsed as
    Python literals (tables of options), the others by the setting's type."""
    if "=" not in text:
        raise ValueError(f"--set expects key=value, got {text!r}")
    key, value = text.split("=", 1)
    parts = key.strip().split(".")
    if parts[0] in ("task", "mode_tasks"):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            pass  # a bare word such as "off" stays a string
    out: dict[str, Any] = {}
    node = out
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def _names(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.toml"))


def available_presets() -> list[str]:
    return _names(PRESETS_DIR)


def available_recipes() -> list[str]:
    return _names(RECIPES_DIR)


def _apply_file(cfg: TrainConfig, folder: Path, name: str, kind: str) -> None:
    path = folder / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown {kind} {name!r}; available: {_names(folder)}")
    with path.open("rb") as f:
        apply(cfg, tomllib.load(f))


def load_config(preset: str = "paper", overrides: list[str] = (), recipe: str = "rl") -> TrainConfig:
    """A preset (sizes, budgets) with a recipe (what is trained, how) on top, then ``key=value``
    overrides, in order."""
    cfg = TrainConfig(preset=preset, recipe=recipe)
    _apply_file(cfg, PRESETS_DIR, preset, "preset")
    _apply_file(cfg, RECIPES_DIR, recipe, "recipe")
    for text in overrides:
        apply(cfg, parse_override(text))
    library = cfg.task.get("motion_library")
    if isinstance(library, str):  # as typed, it would only resolve from the folder it was typed in
        cfg.task["motion_library"] = str(Path(library).expanduser().resolve())
    check(cfg)
    return cfg


# Bounds on single settings: (the bound as the error states it, whether a value keeps it, the
# settings). Sizes and budgets are at least 1 (a zero divides or trains nothing); a seed or a time
# limit may be 0 but not negative (TorchThreads checks run.update_threads itself); rates, the
# action std and the evaluation length are > 0.
BOUNDS = (
    (">= 1", lambda v: v >= 1, {
        "run": ("num_worlds", "total_frames", "checkpoint_every_frames", "eval_episodes", "torch_threads"),
        "ppo": ("frames_per_batch", "num_epochs", "num_minibatches"),
        "model": ("embed_dim", "num_heads", "num_blocks", "memory_length", "hidden_size")}),
    (">= 0", lambda v: v >= 0, {"run": ("seed", "max_minutes")}),
    ("> 0", lambda v: v > 0, {
        "ppo": ("lr", "clip_epsilon", "max_grad_norm"), "model": ("init_std",), "run": ("eval_seconds",)}),
)
# Layer widths, each at least 1 (an empty list is a linear map).
WIDTHS = ("upper_hidden", "critic_hidden")
# Numbers in [0, 1] (discount and GAE lambda; 0 = one-step TD); Adam's betas lie in [0, 1).
DISCOUNTS = ("gamma", "lmbda")


def check(cfg: TrainConfig) -> None:
    """Refuse a config that could not run, naming the setting, before anything is built."""
    for section in ("run", "model", "ppo", "curriculum"):  # first: a NaN keeps no bound either
        for f in fields(getattr(cfg, section)):
            value = getattr(getattr(cfg, section), f.name)
            numbers = value if isinstance(value, tuple) else (value,)
            if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
                raise ValueError(f"{section}.{f.name} must be a finite number, got {value}")
    for bound, holds, settings in BOUNDS:
        for section, names in settings.items():
            for name in names:
                value = getattr(getattr(cfg, section), name)
                if not holds(value):
                    raise ValueError(f"{section}.{name} must be {bound}, got {value}")
    for name in WIDTHS:
        if any(width < 1 for width in getattr(cfg.model, name)):
            raise ValueError(f"model.{name}: every width must be >= 1, got {list(getattr(cfg.model, name))}")
    _check_mode_tasks(cfg)
    for name in DISCOUNTS:
        if not 0 <= getattr(cfg.ppo, name) <= 1:
            raise ValueError(f"ppo.{name} must be in [0, 1], got {getattr(cfg.ppo, name)}")
    if len(cfg.ppo.betas) != 2 or not all(0 <= b < 1 for b in cfg.ppo.betas):
        raise ValueError(f"ppo.betas must be two numbers in [0, 1), got {list(cfg.ppo.betas)}")
    if cfg.ppo.frames_per_batch % cfg.run.num_worlds:  # every world steps equally often per batch
        raise ValueError(f"ppo.frames_per_batch ({cfg.ppo.frames_per_batch}) must be a multiple of "
                         f"run.num_worlds ({cfg.run.num_worlds})")
    if cfg.ppo.frames_per_batch % cfg.ppo.num_minibatches:  # torch.chunk would cut fewer, uneven ones
        raise ValueError(f"ppo.frames_per_batch ({cfg.ppo.frames_per_batch}) must be a multiple of "
                         f"ppo.num_minibatches ({cfg.ppo.num_minibatches})")
    if cfg.run.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"run.device={cfg.run.device!r}, but this torch has no CUDA device "
                             f"(torch {torch.__version__}); use run.device=cpu")
    from jaeger_marl.task import TaskConfig

    try:  # the task options, checked as the env will take them
        TaskConfig.from_kwargs(mode=cfg.run.mode, **cfg.task)
    except TypeError as exc:
        raise ValueError(f"task: {exc}") from None
