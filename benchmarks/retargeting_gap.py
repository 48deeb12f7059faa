"""Why the shipped MLP retargeter trails the IK on real motion: per-keypoint errors, and how far
each clip's MLP inputs lie outside the distribution the MLP was trained on.

Clips: one held-out procedural clip (seed 10001, 20 s, for reference) and the two real OMOMO
clips (fetched with ``pip download`` into ``--cache`` as in ``retargeting.py``). For each clip:

- the mean error (m) of every keypoint for the per-frame IK teacher and for the MLP, both after
  the ground-contact fix, against the stage-1-scaled human targets;
- the MLP inputs' z-scores against the normalisation stored with the weights (the training
  pairs' per-feature mean and std): their mean |z|, the share of |z| > 3 and the largest |z| with
  the keypoint and axis it belongs to. Inputs many standard deviations out mean the network is
  extrapolating, which no amount of fitting on the same kind of data repairs.

    python benchmarks/retargeting_gap.py [--robot h1|h1_2|all]     # about 30 s on one thread
"""

from __future__ import annotations

import argparse
import datetime
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from jaeger_marl.motion.features import pose_features
from jaeger_marl.motion.ik import IKConfig
from jaeger_marl.motion.mlp import MLPRetargeter, default_weights_path
from jaeger_marl.motion.retarget import IKMethod, Retargeter
from jaeger_marl.motion.sources.holosoma import fetch_omomo, load_omomo
from jaeger_marl.motion.sources.procedural import procedural_motion
from jaeger_marl.atomic import atomic_write
from jaeger_marl.robots import ROBOT_NAMES, get_robot
from provenance import git_revision, machine, results_file

HERE = Path(__file__).resolve().parent
AXES = "xyz"


def keypoint_errors(retargeter: Retargeter, motion) -> tuple[np.ndarray, object]:
    """(K,) mean error per keypoint over the clip, and the retargeted clip."""
    (rc,) = retargeter.retarget(motion)
    c = rc.clip
    points = retargeter.poser.keypoints(rc.keypoints, c.root_pos, c.root_quat, c.dof_pos)
    return np.linalg.norm(points - rc.targets, axis=-1).mean(axis=0), rc


def input_coverage(mlp: MLPRetargeter, rc) -> dict:
    """z-scores of the clip's MLP inputs against the training normalisation."""
    z = np.abs((pose_features(rc.targets, rc.keypoints) - mlp.in_mean) / mlp.in_std)
    worst = int(z.max(axis=0).argmax())
    keypoint = rc.keypoints[1 + worst // 3].name  # features skip the pelvis, 3 axes per keypoint
    return {"mean": z.mean(), "over3": (z > 3).mean(), "max": z.max(), "where": f"{keypoint} {AXES[worst % 3]}"}


def robot_section(name: str, clips: dict, iterations: int) -> list[str]:
    robot = get_robot(name)
    mlp = MLPRetargeter.load(default_weights_path(name))
    with_ik, with_mlp = (Retargeter(robot, method, human_criteria=None, robot_criteria=None)
                        for method in (IKMethod(robot, config=IKConfig(iterations=iterations)), mlp))
    errors, coverage, kps = {}, {}, None
    for label, motion in clips.items():
        errors[label, "IK"], _ = keypoint_errors(with_ik, motion)
        errors[label, "MLP"], rc = keypoint_errors(with_mlp, motion)
        coverage[label], kps = input_coverage(mlp, rc), [k.name for k in rc.keypoints]
        print(f"[{name}] {label}: IK {errors[label, 'IK'].mean():.4f} m, MLP {errors[label, 'MLP'].mean():.4f} m",
              flush=True)
    lines = [f"## {name}", "", "Mean error per keypoint (m):", "",
             "| clip | method | mean | " + " | ".join(kps) + " |", "|---" * (len(kps) + 3) + "|"]
    for (label, method), e in errors.items():
        lines.append(f"| {label} | {method} | {e.mean():.3f} | " + " | ".join(f"{v:.3f}" for v in e) + " |")
    lines += ["", "MLP inputs against the training normalisation:", "",
              "| clip | mean abs z | share abs z > 3 | max abs z | at |", "|---|---|---|---|---|"]
    for label, c in coverage.items():
        lines.append(f"| {label} | {c['mean']:.2f} | {c['over3']:.3f} | {c['max']:.1f} | {c['where']} |")
    return lines + [""]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=[*ROBOT_NAMES, "all"], default="all")
    p.add_argument("--ik-iterations", type=int, default=300)
    p.add_argument("--cache", type=Path, default=HERE / ".cache", help="where the OMOMO clips are fetched to")
    p.add_argument("--out", type=results_file, default=HERE / "results" / "retargeting_gap.md")
    args = p.parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    torch.set_num_threads(1)
    clips = {"procedural seed 10001 (held out)": procedural_motion(20.0, seed=10_001)}
    clips.update({path.stem: load_omomo(path) for path in fetch_omomo(args.cache)})
    lines = ["# Where the MLP retargeter trails the IK on real motion", "",
             f"- command: `{shlex.join(['python', 'benchmarks/retargeting_gap.py', *given])}`",
             f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; git "
             f"{git_revision()}; machine: {machine()}",
             f"- IK: per frame, {args.ik_iterations} iterations; MLP: the shipped weights", ""]
    for name in ROBOT_NAMES if args.robot == "all" else (args.robot,):
        lines += robot_section(name, clips, args.ik_iterations)
    with atomic_write(args.out) as f:
        f.write("\n".join(lines).encode())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
