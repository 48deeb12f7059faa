"""Distillation (paper section 3.3): one student network for both modes, next to its teachers.

Takes a root-mode and a pose-mode teacher (by default the ``jaeger`` seed-0 runs of the tracking
grid's ``long`` budget, ``benchmarks/tracking.py --budget long``: at the ``budget`` one nothing has
learned yet), runs ``jaeger-marl distill``, and writes
``benchmarks/results/distillation.md`` with the student's and the teachers' metrics in both
modes and the command. The evaluation is ``jaeger-marl distill``'s own: 32 robots x 10 s on the
held-out clips, seed 12345 for teachers and student alike. The tracking tables evaluate each
run with its own seed + 1000, so compare the teachers here with the student, not with those.

    python benchmarks/distillation.py [--root CKPT --pose CKPT] [--frames 100000]
"""

from __future__ import annotations

import argparse
import datetime
import json
import shlex
import subprocess
import sys
from pathlib import Path

from jaeger_marl.agents.evaluate import markdown_table
from jaeger_marl.atomic import atomic_write
from jaeger_marl.cli_args import positive_int
from provenance import git_revision, machine

OUT = Path(__file__).with_name("results") / "distillation.md"
GRID = "runs/tracking/h1-{mode}-jaeger-s0-long/checkpoints/last.pt"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default=GRID.format(mode="root"))
    parser.add_argument("--pose", default=GRID.format(mode="pose"))
    parser.add_argument("--frames", type=positive_int, default=100_000)
    parser.add_argument("--run-dir", default="runs/distilled-h1")
    args = parser.parse_args()
    for mode in ("root", "pose"):
        if not Path(getattr(args, mode)).is_file():
            parser.error(f"--{mode}: no checkpoint at {getattr(args, mode)} (run benchmarks/tracking.py "
                         "first, or pass a checkpoint)")
    command = ["jaeger-marl", "distill", "--root", args.root, "--pose", args.pose,
               "--frames", str(args.frames), "--run-dir", args.run_dir]
    eval_json = Path(args.run_dir) / "eval.json"
    reused = eval_json.exists()
    if reused:  # a finished run is reported again, but only for the arguments it was made with
        made_with = (Path(args.run_dir) / "command.txt").read_text().splitlines()[-1]
        if made_with != shlex.join(command):
            parser.error(f"--run-dir {args.run_dir} holds a run made by `{made_with}`, not these "
                         "arguments; pass another --run-dir")
    else:
        subprocess.run([sys.executable, "-m", "jaeger_marl.cli", *command[1:]], check=True)
    tables = json.loads(eval_json.read_text())
    # a run finished by an earlier invocation was made by a checkout and machine this one cannot name
    origin = "earlier (reused run)" if reused else f"{git_revision()} on {machine()}"
    finished = datetime.date.fromtimestamp(eval_json.stat().st_mtime)
    lines = ["# Distillation: one network for root and pose mode", "",
             f"Command: `{' '.join(command)}`  ",
             f"Summary: `python {' '.join(sys.argv)}`  ",
             f"Code: git {origin}  ",
             f"Date: {finished}; {args.frames:,} distillation frames (half per mode), "
             "DAgger (the student acts, the matching teacher labels); evaluation on held-out clips, "
             "32 robots x 10 s, deterministic actions.", ""]
    for mode, rows in tables.items():
        lines += [f"## {mode} mode", "", markdown_table(rows), ""]
    with atomic_write(OUT) as f:
        f.write("\n".join(lines).encode())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
