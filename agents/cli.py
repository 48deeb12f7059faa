"""``jaeger-marl train | eval | play``: the learning side of the command line."""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import shlex
import sys
from pathlib import Path
from typing import Callable

from jaeger_marl import MissingExtra
from jaeger_marl.cli_args import output_file, positive_float, positive_int

from .config import available_presets, available_recipes


# What the learning commands import (the [train] extra); eval and play of an .onnx file too, as
# they score it in the TorchRL env.
TRAIN_MODULES = ("torch", "torchrl", "tensordict", "matplotlib", "imageio")


def _needs_train_extra(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """A learning command that first checks for the extra: one line naming it, instead of an
    ImportError from deep inside the command."""
    @functools.wraps(command)
    def checked(args: argparse.Namespace) -> int:
        missing = [name for name in TRAIN_MODULES if importlib.util.find_spec(name) is None]
        if missing:
            raise MissingExtra(f"jaeger-marl {args.command} needs the [train] extra (missing "
                               f"{', '.join(missing)}): pip install 'jaeger-marl[train]'")
        return command(args)
    return checked


def usable_device(device: str) -> str:
    """``device``, or the CPU for a CUDA device this torch does not have: a policy trained on a
    GPU is scored and exported with the same weights where there is none."""
    import torch

    return "cpu" if device.startswith("cuda") and not torch.cuda.is_available() else device


def load_actor_critic(checkpoint_path: str | Path, device: str | None = None):
    """(config, the networks with the checkpoint's weights, each group's observation width) of
    a MAPPO or distillation checkpoint, on ``device`` (default: the run's own, see
    :func:`usable_device`), which the returned config's ``run.device`` names."""
    from . import checkpoint as ckpt
    from .policy import build_policy
    from .trainer import make_env

    state = ckpt.load(checkpoint_path)
    cfg = ckpt.saved_config(state, checkpoint_path)
    cfg.run.device = device or usable_device(cfg.run.device)
    env = make_env(cfg, num_worlds=1)
    try:
        policy = build_policy(env, cfg.model)
        widths = {g: env.observation_spec[g, "observation"].shape[-1] for g in ("upper", "lower")}
    finally:
        env.close()
    for name, module in policy.modules().items():
        try:
            module.load_state_dict(state["modules"][name])
        except (KeyError, TypeError, RuntimeError) as exc:  # missing, not weights, other sizes
            detail = " ".join(str(exc).split())[:300]
            raise ValueError(f"{checkpoint_path}: the {name!r} weights do not fit the checkpoint's own "
                             f"config ({type(exc).__name__}: {detail})") from None
        ckpt.refuse_non_finite(module, f"{checkpoint_path}: the {name!r} weights")
        module.to(cfg.run.device)  # loaded on the CPU; it acts in an env on the run's device
    return cfg, policy, widths


def _rsl_rl_run(path: Path) -> bool:
    return path.name == "policy.pt" and (path.parent / "config.json").is_file()


def load_policy(checkpoint_path: str | Path):
    """(config, actor) from a checkpoint, an exported ``.onnx`` file, or an rsl_rl baseline run's
    ``policy.pt``; the actor maps an env tensordict to both groups' actions."""
    path = Path(checkpoint_path)
    if path.suffix == ".onnx":
        from .onnx_actor import OnnxActor

        actor = OnnxActor(path)
        return actor.config, actor
    if _rsl_rl_run(path):
        from jaeger_marl.robots import get_robot

        from . import rsl_rl_baseline
        from .config import read_config

        cfg = read_config(path.parent / "config.json")
        cfg.run.device = usable_device(cfg.run.device)
        return cfg, rsl_rl_baseline.load_actor(path.parent, get_robot(cfg.run.robot), cfg.run.device)
    cfg, policy, _ = load_actor_critic(path)
    return cfg, policy.acting


def _policy_in_mode(args: argparse.Namespace):
    """``load_policy``, switched to ``--mode`` when given (a distilled student acts in both)."""
    cfg, actor = load_policy(args.checkpoint)
    if args.mode:
        if args.mode != cfg.run.mode and args.mode not in cfg.mode_tasks:  # not a distilled student
            print(f"note: {args.checkpoint} was trained in {cfg.run.mode} mode only; it acts in "
                  f"{args.mode} mode on its own run's task settings", file=sys.stderr)
        cfg.in_mode(args.mode)
    return cfg, actor


def _add_mode_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--mode", choices=("root", "pose"),
                        help=f"{what} in this mode instead of the training mode (distilled students)")


def compare(cfg, actor, episodes: int, seconds: float, seed: int) -> dict[str, dict[str, float]]:
    """Evaluation rows for the trained policy and the zero-action baseline, same worlds and seed."""
    from .evaluate import evaluate

    return {"trained": evaluate(cfg, actor, episodes=episodes, seconds=seconds, seed=seed),
            "zero-action": evaluate(cfg, None, episodes=episodes, seconds=seconds, seed=seed)}


def _record_command(run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "command.txt").open("a") as f:  # every invocation, resumes included
        f.write(" ".join(shlex.quote(a) for a in ["jaeger-marl", *sys.argv[1:]]) + "\n")


def _train_mappo(cfg, run_dir: Path | None, resume: bool):
    """(run directory, saved actor, learning-curve data) of a MAPPO recipe."""
    from .trainer import MappoRun

    run = MappoRun(cfg, run_dir, resume=resume)
    _record_command(run.dir)
    if resume:
        print(f"resumed {run.dir} at {run.trainer.collected_frames} frames", flush=True)
    print(f"training {cfg.run.robot} in {cfg.run.mode} mode, recipe {cfg.recipe!r}, preset {cfg.preset!r}, "
          f"{cfg.run.total_frames:,} frames on {cfg.run.num_worlds} worlds -> {run.dir}", flush=True)
    run.train()
    run.close()
    _, actor = load_policy(run.checkpoint_path)  # the saved actor, exactly what eval/play use
    return run.dir, actor, {"checkpoint": run.checkpoint_path, "metrics": run.dir / "metrics.csv",
                            "dt": run.env.base_env.task.dt}


def _train_rsl_rl(cfg, run_dir: Path | None, resume: bool):
    from . import rsl_rl_baseline
    from .config import write_config
    from .trainer import fresh_run_dir, refuse_existing_run

    if resume:
        raise ValueError("--resume: rsl_rl baseline runs keep no mid-run checkpoint; start the run again")
    run_dir = run_dir or fresh_run_dir(cfg)
    refuse_existing_run(run_dir)
    env = rsl_rl_baseline.RslRlVecEnv(cfg)  # first: a start that fails here leaves no run directory
    try:
        runner = rsl_rl_baseline.make_runner(cfg, env, run_dir)
        _record_command(run_dir)
        write_config(cfg, run_dir)
        print(f"training {cfg.run.robot} in {cfg.run.mode} mode with rsl_rl's PPO (single MLP), preset "
              f"{cfg.preset!r}, {cfg.run.total_frames:,} frames on {cfg.run.num_worlds} worlds -> {run_dir}",
              flush=True)
        policy = rsl_rl_baseline.train(cfg, runner, run_dir)
    finally:
        env.close()
    return run_dir, load_policy(policy)[1], {"policy": policy}


TRAIN_DEFAULTS = {"robot": "h1", "mode": "root", "preset": "quick", "recipe": "jaeger"}


@_needs_train_extra
def _train(args: argparse.Namespace) -> int:
    from jaeger_marl.atomic import atomic_write

    from .config import load_config, read_config
    from .evaluate import markdown_table
    from .plots import learning_curve

    given = ["--" + name.replace("_", "-") for name in (*TRAIN_DEFAULTS, "run_dir", "set")
             if getattr(args, name)]
    if args.resume:
        if given:
            raise ValueError(f"--resume continues a run with its own config.json; it takes no "
                             f"{', '.join(given)} (start a new run to change them)")
        run_dir = Path(args.resume)
        config_path = run_dir / "config.json"
        if not config_path.is_file():
            raise FileNotFoundError(f"--resume: no config.json in {run_dir}")
        cfg = read_config(config_path)
    else:
        chosen = {name: getattr(args, name) or default for name, default in TRAIN_DEFAULTS.items()}
        overrides = [f"run.robot={chosen['robot']}", f"run.mode={chosen['mode']}", *args.set]
        cfg = load_config(chosen["preset"], overrides, recipe=chosen["recipe"])
        run_dir = Path(args.run_dir) if args.run_dir else None
    train = _train_rsl_rl if cfg.recipe == "rsl_rl" else _train_mappo
    run_dir, actor, outputs = train(cfg, run_dir, bool(args.resume))
    rows = compare(cfg, actor, cfg.run.eval_episodes, cfg.run.eval_seconds, seed=cfg.run.seed + 1000)
    with atomic_write(run_dir / "eval.json") as f:  # its presence means the run is complete
        f.write(json.dumps(rows, indent=2).encode())
    if "metrics" in outputs:
        outputs["plot"] = learning_curve(outputs["metrics"], run_dir / "learning_curve.png",
                                         outputs.pop("dt"), baseline=rows["zero-action"])
    print(f"\nevaluation: {cfg.run.eval_episodes} robots x {cfg.run.eval_seconds:g} s, deterministic actions")
    print(markdown_table(rows))
    print(f"\nrun directory: {run_dir}")
    for name, path in {**outputs, "config": run_dir / "config.json"}.items():
        print(f"  {name + ':':<11} {path}")
    return 0


@_needs_train_extra
def _distill(args: argparse.Namespace) -> int:
    from jaeger_marl.atomic import atomic_write

    from .distill import DistillRun
    from .evaluate import evaluate, markdown_table

    run = DistillRun({"root": args.root, "pose": args.pose}, args.run_dir, args.frames, lr=args.lr)
    _record_command(run.dir)
    print(f"distilling {args.root} (root) and {args.pose} (pose) into one network, "
          f"{args.frames:,} frames -> {run.dir}", flush=True)
    path = run.train()
    cfg, student = load_policy(path)
    tables = {}
    for mode, teacher_path in (("root", args.root), ("pose", args.pose)):
        mode_cfg, teacher = load_policy(teacher_path)
        cfg.in_mode(mode)  # the student in the teacher's own task, as distillation trained it
        kw = dict(episodes=args.episodes, seconds=args.seconds, seed=args.seed)
        tables[mode] = {f"{mode} teacher": evaluate(mode_cfg, teacher, **kw),
                        "distilled student": evaluate(cfg, student, **kw)}
        print(f"\n{mode} mode: {args.episodes} robots x {args.seconds:g} s")
        print(markdown_table(tables[mode]))
    with atomic_write(run.dir / "eval.json") as f:  # as train's: written whole or not at all
        f.write(json.dumps(tables, indent=2).encode())
    print(f"\nstudent checkpoint: {path} (evaluate with jaeger-marl eval {path} --mode root|pose)")
    return 0


@_needs_train_extra
def _eval(args: argparse.Namespace) -> int:
    from .evaluate import markdown_table

    cfg, actor = _policy_in_mode(args)
    rows = compare(cfg, actor, args.episodes, args.seconds, args.seed)
    print(f"{cfg.run.robot}, {cfg.run.mode} mode: {args.episodes} robots x {args.seconds:g} s")
    print(markdown_table(rows))
    if args.json:
        from jaeger_marl.atomic import atomic_write

        with atomic_write(args.json) as f:
            f.write(json.dumps(rows, indent=2).encode())
    return 0


@_needs_train_extra
def _export(args: argparse.Namespace) -> int:
    from jaeger_marl.robots import get_robot

    from .export import CHECK_STEPS, export_onnx, require_exporter
    from .trainer import make_task

    require_exporter()  # before the checkpoint is read: seconds saved when the extra is missing
    if _rsl_rl_run(Path(args.checkpoint)):
        raise ValueError(f"{args.checkpoint}: an rsl_rl baseline's policy; export it with rsl_rl's own exporter")
    cfg, policy, widths = load_actor_critic(args.checkpoint, device="cpu")  # the graph is a CPU copy
    print(f"exporting {args.checkpoint} ({cfg.run.robot}, {policy.architecture} architecture) to {args.out} ...",
          flush=True)
    # three worlds of the run's own task, for the check on the observations the policy meets
    task = make_task(cfg, 3)
    try:
        worst = export_onnx(policy.policy_step(), get_robot(cfg.run.robot), widths["upper"], widths["lower"],
                            args.out, config=cfg.to_dict(), task=task)
    finally:
        task.close()
    print(f"wrote {args.out}: onnxruntime's actions match torch's to {worst:.1e} over {CHECK_STEPS} steps "
          f"of random observations and of the run's own task "
          f"(run it with jaeger_marl.agents.onnx_policy.OnnxPolicy; score it with jaeger-marl eval {args.out})")
    return 0


FFMPEG_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".mpeg", ".mpg", ".wmv")  # imageio's ffmpeg formats


@_needs_train_extra
def _play(args: argparse.Namespace) -> int:
    import imageio.v2 as imageio
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    from jaeger_marl.atomic import atomic_path
    from jaeger_marl.sim.render import WorldRenderer

    from .trainer import make_env

    out = Path(args.video)
    # ffmpeg's H.264 frames have even sides; imageio would otherwise stretch them to multiples of 16
    encode = {"macro_block_size": 1} if out.suffix.lower() in FFMPEG_SUFFIXES else {}
    if encode and (args.width % 2 or args.height % 2):
        raise ValueError(f"--width/--height: a {out.suffix} video needs even sides, got {args.width}x{args.height}")
    cfg, actor = _policy_in_mode(args)
    cfg.task["episode_length_s"] = args.seconds
    env = make_env(cfg, num_worlds=1, seed=args.seed)
    task, renderer = env.base_env.task, None
    frames = []
    try:
        renderer = WorldRenderer(task.sim, width=args.width, height=args.height)
        td = env.reset()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(task.max_steps):
                td = env.step(actor(td))
                frames.append(renderer.render(0))
                if task.terminated[0] or task.truncated[0]:
                    break
                td = step_mdp(td)
    finally:  # also on an error or Ctrl-C: the OpenGL context and the simulator's threads
        if renderer is not None:
            renderer.close()
        env.close()
    with atomic_path(out) as tmp:  # an interrupted encode leaves no truncated video
        imageio.mimsave(tmp, frames, fps=round(1.0 / task.dt), **encode)
    print(f"wrote {len(frames)} frames ({len(frames) * task.dt:.1f} s) to {out}"
          f"{' (the robot fell)' if task.terminated[0] else ''}")
    return 0


def add_commands(sub) -> None:
    train = sub.add_parser("train", help="train the dual-level controller with MAPPO")
    # Defaults are filled in by _train (TRAIN_DEFAULTS), so that --resume can tell what was given.
    train.add_argument("--robot", choices=("h1", "h1_2"), help="default h1")
    train.add_argument("--mode", choices=("root", "pose"), help="default root")
    train.add_argument("--preset", choices=available_presets(), help="sizes and budgets (default quick)")
    train.add_argument("--recipe", choices=available_recipes(),
                       help="what is trained and how: the curriculum and the architecture (default jaeger)")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config value, e.g. ppo.lr=3e-4 or task.terrain=rough")
    train.add_argument("--run-dir", help="where to write the run (default runs/<name>)")
    train.add_argument("--resume", metavar="RUN_DIR",
                       help="continue a run from its last checkpoint, with the run's own config")
    train.set_defaults(func=_train)

    ev = sub.add_parser("eval", help="paper metrics of a checkpoint next to the zero-action policy")
    ev.add_argument("checkpoint", help="a checkpoint, an exported .onnx file, or an rsl_rl run's policy.pt")
    ev.add_argument("--episodes", type=positive_int, default=32)
    ev.add_argument("--seconds", type=positive_float, default=10.0)
    ev.add_argument("--seed", type=int, default=12345)
    ev.add_argument("--json", type=output_file("eval.json"), help="also write the metrics to this file")
    _add_mode_option(ev, "evaluate")
    ev.set_defaults(func=_eval)

    distill = sub.add_parser("distill", help="distil a root-mode and a pose-mode controller into one")
    distill.add_argument("--root", required=True, help="checkpoint of the root-mode teacher")
    distill.add_argument("--pose", required=True, help="checkpoint of the pose-mode teacher")
    distill.add_argument("--run-dir", default="runs/distilled")
    distill.add_argument("--frames", type=positive_int, default=500_000)
    distill.add_argument("--lr", type=positive_float, default=3e-4)
    distill.add_argument("--episodes", type=positive_int, default=32)
    distill.add_argument("--seconds", type=positive_float, default=10.0)
    distill.add_argument("--seed", type=int, default=12345)
    distill.set_defaults(func=_distill)

    export = sub.add_parser("export", help="a checkpoint's policy as ONNX, for onnxruntime on the robot")
    export.add_argument("checkpoint")
    export.add_argument("--out", type=output_file("policy.onnx", (".onnx",)), default=Path("policy.onnx"))
    export.set_defaults(func=_export)

    play = sub.add_parser("play", help="render a checkpoint's policy to a video (headless)")
    play.add_argument("checkpoint", help="a checkpoint, an exported .onnx file, or an rsl_rl run's policy.pt")
    play.add_argument("--video", type=output_file("play.mp4"), default=Path("play.mp4"))
    play.add_argument("--seconds", type=positive_float, default=10.0)
    play.add_argument("--seed", type=int, default=0)
    play.add_argument("--width", type=positive_int, default=640)
    play.add_argument("--height", type=positive_int, default=480)
    _add_mode_option(play, "act")
    play.set_defaults(func=_play)
