"""Demonstrated learning: H1, root mode, flat ground, a wall-clock-bounded MAPPO run on this machine.

Trains with the ``cpu`` preset for ``--minutes`` (default 30), then evaluates the final policy and
the zero-action policy on the same 32 robots for 10 s episodes, and writes
``benchmarks/results/learning/`` (README.md with the table and the command, learning_curve.png,
eval.json, config.json, the run's metrics.csv).

    python benchmarks/learning.py --minutes 30
    python benchmarks/learning.py --from-run runs/h1-root-rl-cpu-s0     # summarise a finished run
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
import subprocess
import sys
from pathlib import Path

from jaeger_marl.atomic import atomic_path, atomic_write
from jaeger_marl.cli_args import positive_float
from provenance import git_revision, machine

OUT = Path(__file__).with_name("results") / "learning"


def train(run_dir: Path, minutes: float, extra: list[str]) -> None:
    command = ["jaeger-marl", "train", "--robot", "h1", "--mode", "root", "--preset", "cpu", "--recipe", "rl",
               "--set", "run.total_frames=1000000000", "--set", f"run.max_minutes={minutes:g}",
               "--set", "run.eval_episodes=32", "--set", "run.eval_seconds=10",
               *[a for s in extra for a in ("--set", s)], "--run-dir", str(run_dir)]
    subprocess.run([sys.executable, "-m", "jaeger_marl.cli", *command[1:]], check=True)


def last_value(metrics_csv: Path, metric: str) -> tuple[int, float]:
    last = (0, float("nan"))
    for line in metrics_csv.read_text().splitlines()[1:]:
        frames, name, value = line.split(",")
        if name == metric:
            last = (int(frames), float(value))
    return last


def summarise(run_dir: Path, command: list[str], made_here: bool) -> str:
    """``command``: the training command line(s) the run recorded (one per invocation);
    ``made_here``: trained by this invocation, so this checkout and machine made it (a run given
    with --from-run records neither)."""
    rows = json.loads((run_dir / "eval.json").read_text())
    frames, _ = last_value(run_dir / "metrics.csv", "episode_length")
    config = json.loads((run_dir / "config.json").read_text())
    run = config["run"]
    keys = list(rows["trained"])
    table = ["| policy | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name, metrics in rows.items():
        table.append(f"| {name} | " + " | ".join(f"{metrics[k]:.3f}" for k in keys) + " |")
    first_len = next(float(l.split(",")[2]) for l in (run_dir / "metrics.csv").read_text().splitlines()[1:]
                     if l.split(",")[1] == "episode_length")
    _, final_len = last_value(run_dir / "metrics.csv", "episode_length")
    _, final_ret = last_value(run_dir / "metrics.csv", "episode_return")
    finished = datetime.date.fromtimestamp((run_dir / "eval.json").stat().st_mtime)
    origin = (f"git {git_revision()}; {machine()}" if made_here else
              "code and machine not recorded (summarised with --from-run)")
    return "\n".join([
        "# Demonstrated learning: H1, root mode, flat ground",
        "",
        *[f"Command: `{line}`  " for line in command],
        f"Summary: `python {' '.join(sys.argv)}`  ",
        f"Date: {finished}; {origin}; {frames:,} training frames (torch on "
        f"{run['torch_threads']} thread(s) while collecting and {run.get('update_threads', 1) or 'every core'} "
        f"during the update, MuJoCo pool {config['task'].get('nthread', 1)} threads).",
        "",
        f"Training episodes (finished in a batch, stochastic actions): mean length {first_len:.0f} -> "
        f"{final_len:.0f} steps of 20 ms; final mean return {final_ret:.1f}.",
        "",
        f"Evaluation after training: {run['eval_episodes']} robots, one {run['eval_seconds']:g} s episode "
        "each, deterministic actions, same "
        "worlds and seed for both policies. E_* are mean errors over the frames a robot is up; "
        "mean_return is the shared reward summed over each robot's episode.",
        "",
        *table,
        "",
        "![learning curve](learning_curve.png)",
        "",
    ])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=positive_float, default=30.0)
    parser.add_argument("--run-dir", default="runs/learning-demo")
    parser.add_argument("--from-run", help="summarise this finished run instead of training")
    parser.add_argument("--set", action="append", default=[], help="extra config overrides")
    args = parser.parse_args()
    if args.from_run:
        run_dir = Path(args.from_run)
    else:
        run_dir = Path(args.run_dir)
        if run_dir.exists():
            parser.error(f"--run-dir {run_dir} already holds a run: summarise it with --from-run "
                         f"{run_dir}, or pass another --run-dir")
        train(run_dir, args.minutes, args.set)
    command = (run_dir / "command.txt").read_text().strip().splitlines()
    for name in ("learning_curve.png", "eval.json", "config.json", "metrics.csv"):
        with atomic_path(OUT / name) as tmp:  # a kill mid-copy leaves the previous file
            shutil.copyfile(run_dir / name, tmp)
    summary = summarise(run_dir, command, made_here=not args.from_run)
    with atomic_write(OUT / "README.md") as f:  # last: the files it describes are in place
        f.write(summary.encode())
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
