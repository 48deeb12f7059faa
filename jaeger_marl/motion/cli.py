"""``jaeger-marl retarget`` and ``jaeger-marl train-retargeter``.

Registered by :func:`add_commands`; nothing heavy is imported until a command runs, so
``jaeger-marl --help`` stays fast and works without numpy or torch.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from ..cli_args import non_negative_float, non_negative_int, output_file, positive_float, positive_int

IK_ITERATIONS = 300  # the CLI's IK teacher (the shipped weights' pairs); IKConfig's own default is 400


def _progress(items, desc: str, unit: str):
    """tqdm when it is installed, else a plain counter on stderr."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _counter(items, desc, unit)
    return tqdm(items, desc=desc, unit=unit)


def _counter(items, desc: str, unit: str):
    items = list(items)
    for k, item in enumerate(items, 1):
        print(f"{desc}: {unit} {k}/{len(items)}", file=sys.stderr, flush=True)
        yield item


def _read_mapping(path: str | None) -> dict | None:
    if path is None:
        return None
    try:
        mapping = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"joint mapping file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(mapping, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                for k, v in mapping.items()):
        raise ValueError(f"{path}: a joint mapping must be a JSON object {{\"their name\": \"Pelvis\", ...}}")
    return mapping


def _human_motions(args: argparse.Namespace) -> list:
    """The inputs as HumanMotions: files, then ``--procedural`` generated clips."""
    from .sources import load_motion
    from .sources.procedural import procedural_dataset

    mapping = _read_mapping(args.mapping)
    motions = [load_motion(p, mapping, smpl_model_dir=args.smpl_model_dir, smpl_gender=args.smpl_gender,
                           bvh_scale=args.bvh_scale, bvh_up_axis=args.bvh_up_axis) for p in args.inputs]
    if args.procedural:
        motions += procedural_dataset(args.procedural, args.clip_seconds, seed=args.seed)
    if not motions:
        raise ValueError("no input: give motion files and/or --procedural N")
    return motions


def _add_source_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="*", metavar="INPUT",
                   help="motion files: joint-position .npz, AMASS .npz, .bvh, OMOMO .pt, climbing .npy")
    p.add_argument("--robot", default="h1", choices=("h1", "h1_2"))
    p.add_argument("--mapping", metavar="JSON", help="joint-name mapping {their name: SMPL name}")
    p.add_argument("--smpl-model-dir", metavar="DIR", help="folder with smplh/ or smplx/ model files (AMASS)")
    p.add_argument("--smpl-gender", choices=("neutral", "male", "female"),
                   help="body model for AMASS files (default: each file's own gender field)")
    p.add_argument("--bvh-scale", default="cm", help="metres per BVH unit, or m|cm|mm|inch|cmu")
    p.add_argument("--bvh-up-axis", default="y", choices=("y", "z"))
    p.add_argument("--procedural", type=non_negative_int, default=0, metavar="N", help="add N procedural clips")
    p.add_argument("--clip-seconds", type=positive_float, default=15.0, help="length of procedural clips")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the procedural clips (train-retargeter: also the training seed)")


def _add_ik_options(p: argparse.ArgumentParser, default_iterations: int | None,
                    default_threads: int | None) -> None:
    """The IK teacher's options; ``retarget`` leaves them unset so that other methods can refuse them."""
    p.add_argument("--ik-iterations", type=positive_int, default=default_iterations,
                   help=f"IK iterations per clip (default {IK_ITERATIONS})")
    p.add_argument("--threads", type=positive_int, default=default_threads,
                   help="torch CPU threads of the IK (default 1: its small tensors gain little from "
                        "more, and oversubscribed cores make torch's spinning threads far slower)")


def _set_torch_threads(threads: int) -> None:
    from ._torch import require_torch

    require_torch().set_num_threads(threads)


def _retarget(args: argparse.Namespace) -> int:
    import numpy as np

    from ..robots import get_robot
    from .resample import resampled_length
    from .retarget import Retargeter, build_library

    robot = get_robot(args.robot)
    if args.weights and args.method != "mlp":
        raise ValueError(f"--weights applies to --method mlp, not {args.method}")
    for option in ("smoothness", "ik_iterations", "threads"):
        if getattr(args, option) is not None and args.method != "ik":
            raise ValueError(f"--{option.replace('_', '-')} applies to --method ik, not {args.method}")
    motions = _human_motions(args)
    if args.method == "ik":
        from .ik import TEACHER_SMOOTHNESS, IKConfig
        from .retarget import IKMethod

        _set_torch_threads(args.threads or 1)
        smoothness = TEACHER_SMOOTHNESS if args.smoothness is None else args.smoothness
        method = IKMethod(robot, config=IKConfig(iterations=args.ik_iterations or IK_ITERATIONS,
                                                 smoothness=smoothness))
    elif args.method == "mlp":
        from .mlp import MLPRetargeter, load_default

        method = MLPRetargeter.load(args.weights) if args.weights else load_default(robot.name)
    else:
        from .direct_copy import DirectCopy

        method = DirectCopy(robot)
    try:
        retargeter = Retargeter(robot, method)
    except ValueError as exc:  # the method's robot (the weights' names their file)
        raise ValueError(f"{args.weights}: {exc}" if args.weights else str(exc)) from None
    start = time.perf_counter()
    clips, frames_in = [], 0
    for motion in _progress(motions, "retarget", "clip"):
        frames_in += resampled_length(motion.num_frames, motion.fps, retargeter.fps)
        clips.extend(retargeter.retarget(motion))
    library = build_library(robot, clips)
    library.save(args.out)
    kept = int(library.length.sum())
    error = float(np.concatenate([c.keypoint_error for c in clips]).mean())
    print(f"wrote {args.out}: {len(library)} clips, {kept} frames at 50 Hz for {robot.name} "
          f"({frames_in - kept} of {frames_in} frames dropped by curation), mean keypoint error "
          f"{error:.3f} m, {time.perf_counter() - start:.1f} s ({args.method})")
    return 0


def _train(args: argparse.Namespace) -> int:
    from ..robots import get_robot
    from .ik import TEACHER_SMOOTHNESS, IKConfig
    from .sources.procedural import procedural_dataset
    from .train import TrainConfig, pairs_from_clips, pose_inputs, teacher_clips, train_mlp

    _set_torch_threads(args.threads)
    robot = get_robot(args.robot)
    config = TrainConfig(hidden=args.hidden, activation=args.activation, steps=args.steps,
                         batch=args.batch, learning_rate=args.lr, keypoint_weight=args.keypoint_weight,
                         input_noise=args.input_noise, mirror=args.mirror,
                         unlabelled_fraction=args.unlabelled_fraction, seed=args.seed)
    motions = _human_motions(args)
    clips = teacher_clips(robot, motions, IKConfig(iterations=args.ik_iterations,
                                                   smoothness=TEACHER_SMOOTHNESS), _progress)
    pairs = pairs_from_clips(clips)
    print(f"{pairs.num_frames} IK-teacher pairs from {len(motions)} motions", flush=True)
    # seeds after the labelled procedural clips': no clip is in both sets
    unlabelled = None
    if args.unlabelled_procedural > 0:
        extra = procedural_dataset(args.unlabelled_procedural, args.clip_seconds,
                                   seed=args.seed + args.procedural, arms="wide")
        unlabelled = pose_inputs(robot, extra)
        print(f"{len(unlabelled)} unlabelled poses from {len(extra)} procedural clips", flush=True)
    info = {"command": _command_line("train-retargeter", args)}
    mlp = train_mlp(robot, pairs, config, info=info, log=lambda s: print(s, flush=True),
                    unlabelled=unlabelled)
    mlp.save(args.out)
    print(f"wrote {args.out} ({Path(args.out).stat().st_size / 1024:.0f} KiB)")
    return 0


def _fetch_clips(args: argparse.Namespace) -> int:
    from .sources.holosoma import fetch_climb, fetch_omomo

    if Path(args.dir).exists() and not Path(args.dir).is_dir():
        raise ValueError(f"{args.dir}: not a folder; give the cache folder to fetch the clips into")
    try:
        fetched = (("OMOMO (box carrying)", fetch_omomo(args.dir)), ("climbing mocap", fetch_climb(args.dir)))
    except (RuntimeError, OSError) as exc:  # pip's failure (offline, no space) or the folder's
        raise ValueError(f"fetch-clips into {args.dir}: {exc}") from None
    for label, paths in fetched:
        print(f"{label}: {len(paths)} clips in {paths[0].parent}")
    return 0


def _command_line(name: str, args: argparse.Namespace) -> str:
    """The command that reproduces this run, every option spelled out (stored with the weights)."""
    parts = ["jaeger-marl", name, *map(shlex.quote, args.inputs)]
    for key, value in sorted(vars(args).items()):
        if key in ("inputs", "func", "command") or value is None:
            continue
        option = key.replace("_", "-")
        if isinstance(value, bool):  # a --flag / --no-flag switch
            parts.append(f"--{option}" if value else f"--no-{option}")
            continue
        parts += [f"--{option}", shlex.quote(str(value))]
    return " ".join(parts)


def add_commands(subparsers) -> None:
    """Register ``retarget``, ``train-retargeter`` and ``fetch-clips`` on the main parser's subparsers."""
    p = subparsers.add_parser("retarget", help="human motion files -> robot motion library (.npz)")
    _add_source_options(p)
    _add_ik_options(p, default_iterations=None, default_threads=None)
    p.add_argument("--method", default="ik", choices=("ik", "mlp", "direct"),
                   help="IK teacher, MLP retargeter, or HumanPlus-style direct angle copy")
    p.add_argument("--weights", metavar="NPZ", help="MLP weights (default: the shipped ones)")
    p.add_argument("--smoothness", type=non_negative_float, help="IK temporal smoothness weight (0 = every frame on its "
                   "own; default: the teacher's TEACHER_SMOOTHNESS)")
    p.add_argument("--out", required=True, type=output_file("library.npz"),
                   help="motion library to write (the env's motion_library=)")
    p.set_defaults(func=_retarget)

    t = subparsers.add_parser("train-retargeter", help="train the MLP retargeter on IK-teacher pairs")
    _add_source_options(t)
    _add_ik_options(t, default_iterations=IK_ITERATIONS, default_threads=1)
    t.add_argument("--steps", type=positive_int, default=20000)
    t.add_argument("--batch", type=positive_int, default=512)
    t.add_argument("--lr", type=positive_float, default=2e-3)
    t.add_argument("--hidden", type=positive_int, default=128)
    t.add_argument("--activation", default="silu", choices=("silu", "relu"))
    t.add_argument("--keypoint-weight", type=non_negative_float, default=50.0,
                   help="weight of the mean keypoint distance (m; joint angles clamped to their "
                        "limits) against the normalised regression to the teacher")
    t.add_argument("--input-noise", type=non_negative_float, default=0.005,
                   help="m of Gaussian noise on the input keypoints during training")
    t.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=True,
                   help="also train on the pairs' left-right mirror images (exact for H1 / H1-2)")
    t.add_argument("--unlabelled-procedural", type=non_negative_int, default=0, metavar="N",
                   help="N more procedural clips, with the wide arm ranges, trained on without IK "
                        "labels through the keypoint term only (no teacher cost); their seeds follow "
                        "the labelled clips'")
    t.add_argument("--unlabelled-fraction", type=float, default=0.25,
                   help="share of each batch drawn from the unlabelled poses")
    t.add_argument("--out", required=True, type=output_file("mlp.npz"), help="weights file to write (.npz)")
    t.set_defaults(func=_train)

    f = subparsers.add_parser("fetch-clips", help="fetch the real human clips of holosoma-retargeting "
                              "(OMOMO, climbing mocap) with pip download, ~100 MB once")
    f.add_argument("dir", help="cache folder; the clips land in DIR/omomo and DIR/climb")
    f.set_defaults(func=_fetch_clips)
