"""The policy step on the robot: torch (``DeployedPolicy``) against onnxruntime (``OnnxPolicy``,
the file ``jaeger-marl export`` writes), measured in one run.

One 50 Hz step of the dual policy (the upper MLP and one GTrXL token against cached memory),
batch 1, one CPU thread each (and onnxruntime on two where there are two cores), the same
observation and weights for all. Interleaved rounds; each runtime's number is its best round
(the least disturbed by other load), and the ratio is torch's time over onnxruntime's on one
thread. Target: <= 1 ms per step. Latency does not depend on the weights, so each preset's
networks stay at their initialisation.

    python benchmarks/deploy.py [--presets cpu,paper] [--rounds 7] [--steps 500]
"""

from __future__ import annotations

import argparse
import datetime
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from jaeger_marl.agents.config import load_config
from jaeger_marl.agents.deploy import DeployedPolicy
from jaeger_marl.agents.export import export_onnx
from jaeger_marl.agents.onnx_policy import OnnxPolicy
from jaeger_marl.agents.policy import build_policy
from jaeger_marl.agents.trainer import make_env
from jaeger_marl.atomic import atomic_write
from jaeger_marl.cli_args import positive_int
from provenance import LoadMeter, git_revision, machine, results_file

RESULTS = Path(__file__).with_name("results")
TARGET_S = 1e-3


def policy_runtimes(cfg, onnx_path: Path | None = None):
    """({runtime: act}, one upper and one lower observation window, the export's largest action
    difference) for ``cfg``'s policy: torch, onnxruntime on one thread and, where the machine
    has two cores, on two; torch only without ``onnx_path``."""
    env = make_env(cfg, num_worlds=1)
    task = env.base_env.task
    robot = task.robot
    policy = build_policy(env, cfg.model)
    upper, lower = task.upper_obs[0].copy(), task.lower_obs[0].copy()
    env.close()
    runtimes = {"torch": DeployedPolicy(policy.policy_step(), robot.default_pose, robot.action_scale).act}
    worst = None
    if onnx_path is not None:
        worst = export_onnx(policy.policy_step(), robot, upper.size, lower.size, onnx_path)
        runtimes["onnxruntime"] = OnnxPolicy(onnx_path, threads=1).act
        if (os.cpu_count() or 1) >= 2:
            runtimes["onnxruntime, 2 threads"] = OnnxPolicy(onnx_path, threads=2).act
    return runtimes, upper, lower, worst


def seconds_per_step(act, upper: np.ndarray, lower: np.ndarray, steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        act(upper, lower)
    return (time.perf_counter() - start) / steps


def measure(preset: str, rounds: int, steps: int, tmp: Path) -> dict:
    torch.set_num_threads(1)
    cfg = load_config(preset)
    runtimes, upper, lower, worst = policy_runtimes(cfg, tmp / f"{preset}.onnx")
    for act in runtimes.values():  # warm-up: allocations, caches, onnxruntime's first runs
        seconds_per_step(act, upper, lower, 100)
    times = {name: [] for name in runtimes}
    meter = LoadMeter()
    for _ in range(rounds):
        for name, act in runtimes.items():
            times[name].append(seconds_per_step(act, upper, lower, steps))
    best = {name: min(t) for name, t in times.items()}
    return {"preset": preset, "width": cfg.model.embed_dim, "best": best,
            "median": {name: float(np.median(t)) for name, t in times.items()}, "worst": worst,
            "load": meter.cores()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", default="cpu,paper")
    parser.add_argument("--rounds", type=positive_int, default=7)
    parser.add_argument("--steps", type=positive_int, default=500, help="policy steps per round and runtime")
    parser.add_argument("--out", type=results_file, default=RESULTS / "deploy.md")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets.split(","):
            print(f"[{preset}] exporting and timing {args.rounds} x {args.steps} steps per runtime ...", flush=True)
            row = measure(preset, args.rounds, args.steps, Path(tmp))
            b = row["best"]
            print(f"[{preset}] " + ", ".join(f"{name} {t * 1e3:.3f} ms" for name, t in b.items()), flush=True)
            rows.append(row)
    names = list(rows[0]["best"])
    lines = [
        "# The policy step: torch against onnxruntime",
        "",
        f"Command: `python {shlex.join(sys.argv)}`  ",
        f"Machine: {machine()}; torch {torch.__version__}; git {git_revision()}; {datetime.date.today()}  ",
        "H1, one 50 Hz step of the dual policy (upper MLP + one GTrXL token against cached memory), "
        "batch 1, one thread each unless named; best of the interleaved rounds (median in brackets), "
        "ms per step; the ratio is against onnxruntime on one thread. "
        "torch: `DeployedPolicy`; onnxruntime: `OnnxPolicy` on the file `jaeger-marl export` writes "
        "(input checks included).",
        "",
        f"| preset | GTrXL width | {' | '.join(names)} | torch / onnxruntime | within 1 ms | "
        "export check: max action difference | other load, cores |",
        "|---|---:|" + "---:|" * len(names) + "---:|---|---:|---:|",
    ]
    for r in rows:
        b, m = r["best"], r["median"]
        within = "; ".join(name for name in names if b[name] <= TARGET_S) or "none"
        load = "n/a" if r["load"] is None else f"{r['load']:.2f}"
        times = " | ".join(f"{b[name] * 1e3:.3f} ({m[name] * 1e3:.3f})" for name in names)
        lines.append(f"| {r['preset']} | {r['width']} | {times} | {b['torch'] / b['onnxruntime']:.1f} | "
                     f"{within} | {r['worst']:.1e} | {load} |")
    with atomic_write(args.out) as f:
        f.write(("\n".join(lines) + "\n").encode())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
