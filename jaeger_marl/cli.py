"""The ``jaeger-marl`` command line."""

from __future__ import annotations

import argparse
import os
import sys
import time

from . import ExportRefused, MissingExtra, RenderingUnavailable, TrainingDiverged
from .cli_args import positive_float, positive_int


def _simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from .robots import get_robot
    from .sim import BatchSim, Randomization

    robot = get_robot(args.robot)
    randomization = Randomization() if args.randomize else Randomization.off()
    sim = BatchSim(robot, args.worlds, nthread=args.threads, randomization=randomization,
                   terrain=args.terrain, seed=args.seed)
    steps = int(round(args.seconds / sim.policy_dt))
    rng = np.random.default_rng(args.seed)
    print(f"{sim}: {robot.num_dof} DoF (upper {len(robot.upper)}, lower {len(robot.lower)}), "
          f"{steps} policy steps of {sim.policy_dt * 1e3:.0f} ms, random PD targets "
          f"(default pose + {robot.action_scale} x U(-1, 1)), randomisation "
          f"{'on' if args.randomize else 'off'}", flush=True)
    falls = 0
    start = time.perf_counter()
    for _ in range(steps):
        actions = rng.uniform(-1.0, 1.0, size=(sim.num_worlds, robot.num_dof))
        sim.step(robot.default_pose + robot.action_scale * actions)
        fallen = np.flatnonzero(sim.base_pos[:, 2] < 0.5 * robot.base_height)
        falls += fallen.size
        if fallen.size:
            sim.reset(fallen)
    elapsed = time.perf_counter() - start
    frames = steps * sim.num_worlds
    print(f"simulated {frames} world-steps ({frames * sim.nsub} physics steps, "
          f"{frames * sim.policy_dt:.0f} s of robot time) in {elapsed:.2f} s: "
          f"{frames / elapsed:,.0f} policy steps/s, {frames * sim.policy_dt / elapsed:,.0f}x real time; "
          f"{falls} falls reset")
    sim.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaeger-marl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="batched rollout of a robot with random PD targets")
    sim.add_argument("--robot", default="h1", choices=("h1", "h1_2"))
    sim.add_argument("--worlds", type=positive_int, default=64)
    sim.add_argument("--threads", type=positive_int, default=2)
    sim.add_argument("--seconds", type=positive_float, default=10.0, help="robot time per world")
    sim.add_argument("--terrain", default="flat", choices=("flat", "rough"))
    sim.add_argument("--randomize", action="store_true", help="paper's domain randomisation")
    sim.add_argument("--seed", type=int, default=0)
    sim.set_defaults(func=_simulate)

    from .agents.cli import add_commands as add_learning_commands
    from .motion.cli import add_commands as add_motion_commands

    add_learning_commands(sub)
    add_motion_commands(sub)
    return parser


def _headless_rendering_default() -> None:
    """On Linux without a display MuJoCo's default OpenGL platform (GLFW) has nothing to open,
    so offscreen frames (``play --video``) use EGL unless MUJOCO_GL says otherwise. Set before
    mujoco is imported, which is when MuJoCo reads it."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _headless_rendering_default()
    try:
        return args.func(args)
    except (ValueError, OSError, MissingExtra, RenderingUnavailable, TrainingDiverged,
            ExportRefused) as exc:  # OSError: files
        print(f"jaeger-marl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # what was saved is whole: every file is written atomically
        print("jaeger-marl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
