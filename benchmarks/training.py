"""Training throughput and policy latency, measured against their baselines in one run.

1. End-to-end MAPPO training frames/s (collection + GAE + PPO update, the real trainer) as a ratio
   to the env-only rate at the same N (the same TorchRL env stepped as the trainer collects, with
   random actions drawn beforehand, no policy). Target (issue 5): >= 0.4 with the ``cpu`` preset.
2. Inference latency of the dual policy for one 50 Hz step (upper MLP + one GTrXL token against
   cached memory), batch 1, one CPU thread, through :class:`DeployedPolicy` (plain torch, what a
   robot loop runs). Target: <= 1 ms.
3. Collection frames/s (policy + env, no update) with torch on 1 and on 2 threads.

    python benchmarks/training.py [--presets cpu,paper] [--worlds 64] [--batches 6]
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

import torch

from jaeger_marl.agents.config import load_config
from jaeger_marl.agents.policy import build_policy
from jaeger_marl.agents.threads import torch_threads
from jaeger_marl.agents.trainer import MappoRun, make_env
from jaeger_marl.atomic import atomic_write
from deploy import policy_runtimes, seconds_per_step
from jaeger_marl.cli_args import positive_int
from provenance import git_revision, machine, results_file

RESULTS = Path(__file__).with_name("results")


def stepping_rate(env, act, steps: int, warmup: int) -> float:
    """Frames/s of ``env`` stepped as the collector steps it (``step_and_maybe_reset``: fallen
    worlds are reset, as in training), with ``act`` filling each step's actions."""
    td = env.reset()
    with torch.no_grad():
        for _ in range(warmup):
            _, td = env.step_and_maybe_reset(act(td))
        start = time.perf_counter()
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(act(td))
        return steps * env.batch_size[0] / (time.perf_counter() - start)


def env_only_rate(cfg, steps: int, bank_size: int = 16) -> float:
    """Frames/s of the batched env alone, stepped as the trainer collects: torch on
    ``run.torch_threads`` (torch's spinning workers on more would slow the physics, which the
    trainer avoids), random actions drawn from the spec beforehand (drawing them is not env work)."""
    with torch_threads(cfg.run.torch_threads):
        env = make_env(cfg)
        bank = [env.full_action_spec.rand() for _ in range(bank_size)]
        count = itertools.count()
        rate = stepping_rate(env, lambda td: td.update(bank[next(count) % bank_size]), steps, warmup=5)
        env.close()
    return rate


def collection_rate(cfg, threads: int, steps: int = 100) -> float:
    """Frames/s of policy + env (no update) with torch on ``threads`` threads: shows why the
    trainer keeps torch on one thread next to MuJoCo's pool."""
    with torch_threads(threads):
        env = make_env(cfg)
        rate = stepping_rate(env, build_policy(env, cfg.model).acting, steps, warmup=10)
        env.close()
    return rate


def training_rate(cfg, batches: int, tmp: Path) -> float:
    """Frames/s of the real trainer over ``batches`` batches, after one warm-up batch."""
    warm = load_config(cfg.preset, [f"run.num_worlds={cfg.run.num_worlds}",
                                    f"run.total_frames={cfg.ppo.frames_per_batch * (batches + 1)}",
                                    f"ppo.frames_per_batch={cfg.ppo.frames_per_batch}",
                                    "run.checkpoint_every_frames=1000000000000"])
    run_dir = tmp / f"train-{cfg.preset}"
    shutil.rmtree(run_dir, ignore_errors=True)  # a scratch run, remade every time
    run = MappoRun(warm, run_dir, progress_bar=False)
    times = []
    run.trainer.register_op("post_steps", lambda: times.append(time.perf_counter()))
    run.train()
    run.close()
    return batches * cfg.ppo.frames_per_batch / (times[-1] - times[0])


def inference_latency(cfg, repeats: int = 2000) -> float:
    """Seconds per policy step for one robot (batch 1) on one thread, deterministic actions,
    through DeployedPolicy (torch; ``benchmarks/deploy.py`` sets it beside onnxruntime)."""
    with torch_threads(1):
        runtimes, upper, lower, _ = policy_runtimes(cfg)
        seconds_per_step(runtimes["torch"], upper, lower, 100)
        return seconds_per_step(runtimes["torch"], upper, lower, repeats)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", default="cpu,paper")
    parser.add_argument("--worlds", type=positive_int, default=64)
    parser.add_argument("--batches", type=positive_int, default=6)
    parser.add_argument("--out", type=results_file, default=RESULTS / "training.md")
    parser.add_argument("--tmp", default="/tmp/jaeger-training-bench")
    args = parser.parse_args()
    rows = []
    for preset in args.presets.split(","):
        cfg = load_config(preset, [f"run.num_worlds={args.worlds}",
                                   f"ppo.frames_per_batch={args.worlds * 48}"])
        # The env-only baseline moves by tens of percent between measurements on a shared VM, so it
        # is taken three times around the training measurement and the median is the baseline.
        print(f"[{preset}] env-only rate, training rate over {args.batches} batches ...", flush=True)
        env_rates = [env_only_rate(cfg, steps=300)]
        train_rate = training_rate(cfg, args.batches, Path(args.tmp))
        env_rates.append(env_only_rate(cfg, steps=300))
        print(f"[{preset}] inference latency ...", flush=True)
        latency = inference_latency(cfg)
        collect = {k: collection_rate(cfg, k) for k in (1, 2)}
        env_rates.append(env_only_rate(cfg, steps=300))
        env_rate = statistics.median(env_rates)
        rows.append((preset, cfg.model.embed_dim, env_rates, train_rate, train_rate / env_rate, latency,
                     collect))
        print(f"[{preset}] env {env_rate:,.0f} f/s (of {', '.join(f'{r:,.0f}' for r in env_rates)}), "
              f"train {train_rate:,.0f} f/s (ratio {train_rate / env_rate:.2f}), "
              f"latency {latency * 1e3:.3f} ms", flush=True)
    lines = [
        "# Training throughput and policy latency",
        "",
        f"Command: `python {' '.join(sys.argv)}`  ",
        f"Machine: {machine()}; git {git_revision()}; torch {torch.__version__}; "
        f"{datetime.date.today()}  ",
        f"H1, root mode, N = {args.worlds} worlds, frames per batch = 48 x N; the training rate includes "
        "collection, GAE and the PPO update (2 epochs x 4 minibatches), recipe `rl` (plain MAPPO; "
        "the `jaeger` recipe of `jaeger-marl train` also runs a frozen base copy during its init "
        "stage). MuJoCo threads (`task.nthread`) per preset: "
        + ", ".join(f"{p} {load_config(p).task.get('nthread', 1)}" for p in args.presets.split(","))
        + f", on {os.cpu_count()} cores.",
        "",
        "| preset | GTrXL width | env-only frames/s (median of 3: before, after training, last) | "
        "training frames/s | ratio (target >= 0.4) | "
        "policy step, batch 1, 1 thread (target <= 1 ms) | collection frames/s, torch 1 / 2 threads |",
        "|---|---|---|---|---|---|---|",
    ]
    for preset, width, env_rates, train_rate, ratio, latency, collect in rows:
        spread = " / ".join(f"{r:,.0f}" for r in env_rates)
        lines.append(f"| {preset} | {width} | {statistics.median(env_rates):,.0f} ({spread}) | "
                     f"{train_rate:,.0f} | {ratio:.2f} | "
                     f"{latency * 1e3:.3f} ms | {collect[1]:,.0f} / {collect[2]:,.0f} |")
    with atomic_write(args.out) as f:
        f.write(("\n".join(lines) + "\n").encode())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
