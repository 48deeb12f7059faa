"""The paper's tracking benchmarks and ablations (Tables "root-based mode", "pose-based mode" and
the two ablation tables): every recipe trained with the same frame budget, then evaluated by the
paper's protocol on clips held out from training.

Each cell of the grid (robot x mode x recipe x seed) is one ``jaeger-marl train`` run in
``--runs-dir``; its evaluation (the one ``jaeger-marl train`` ends with: deterministic actions,
``--episodes`` robots (32) for ``--seconds`` (10 s), on the worlds of seed ``run.seed + 1000``,
root mode with random commands in the training ranges) is appended to
``benchmarks/results/tracking/cells.json``. Cells already there are skipped and a killed cell's
run is resumed from its last checkpoint (every ``run.checkpoint_every_frames``, 500k: the
``budget`` and ``long`` cells start again), so a grid can be completed over several sittings;
the tables, the plot and the marl-eval JSON are regenerated from every cell on record.

    python benchmarks/tracking.py                                   # budget grid: H1, both modes
    python benchmarks/tracking.py --budget long                     # 4x the frames
    python benchmarks/tracking.py --robots h1 h1_2 --seeds 0 1 2 3 4 --budget paper   # the full grid
    python benchmarks/tracking.py --report                          # only rebuild tables and plots
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaeger_marl.agents.evaluate import POSE_METRICS, ROOT_METRICS
from jaeger_marl.atomic import atomic_write
from jaeger_marl.cli_args import positive_float, positive_int
from provenance import git_revision, machine

OUT = Path(__file__).with_name("results") / "tracking"
RECIPES = ("jaeger", "jaeger-no-init", "jaeger-single", "rl", "rsl_rl")
# Preset and per-cell frame budget; the paper trains far longer on 4096 GPU worlds.
BUDGETS = {"budget": ("cpu", 100_000), "long": ("cpu", 400_000), "paper": ("paper", 2_000_000_000)}


def cell_key(robot: str, mode: str, recipe: str, seed: int, budget: str) -> str:
    return f"{robot}/{mode}/{recipe}/s{seed}/{budget}"


def load_cells() -> dict:
    path = OUT / "cells.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def save_cells(cells: dict) -> None:
    """Atomically: a killed benchmark never leaves a half-written record."""
    OUT.mkdir(parents=True, exist_ok=True)
    tmp = OUT / "cells.json.tmp"
    tmp.write_text(json.dumps(cells, indent=1, sort_keys=True))
    os.replace(tmp, OUT / "cells.json")


def run_cell(robot: str, mode: str, recipe: str, seed: int, budget: str, runs_dir: Path,
             episodes: int, seconds: float) -> dict:
    preset, frames = BUDGETS[budget]
    run_dir = runs_dir / f"{robot}-{mode}-{recipe}-s{seed}-{budget}"
    if recipe == "rsl_rl" and run_dir.exists() and not (run_dir / "eval.json").exists():
        print(f"{run_dir}: an unfinished rsl_rl run (it keeps no checkpoint) is started again")
        shutil.rmtree(run_dir)
    command = ["jaeger-marl", "train", "--robot", robot, "--mode", mode, "--recipe", recipe,
               "--preset", preset, "--run-dir", str(run_dir),
               "--set", f"run.total_frames={frames}", "--set", f"run.seed={seed}",
               "--set", f"run.eval_episodes={episodes}", "--set", f"run.eval_seconds={seconds:g}"]
    resumed = (run_dir / "checkpoints" / "last.pt").exists() and not (run_dir / "eval.json").exists()
    if resumed:  # a killed cell goes on from its checkpoint; its record keeps the command it began with
        command = ["jaeger-marl", "train", "--resume", str(run_dir)]
    reused = (run_dir / "eval.json").exists()
    if not reused:
        print(f"\n=== {cell_key(robot, mode, recipe, seed, budget)}: {' '.join(command)}", flush=True)
        # The CLI of this interpreter's install, whether or not its scripts are on PATH.
        subprocess.run([sys.executable, "-m", "jaeger_marl.cli", *command[1:]], check=True)
    rows = json.loads((run_dir / "eval.json").read_text())
    began_with = (run_dir / "command.txt").read_text().splitlines()[0]
    if reused and began_with != shlex.join(command):  # its record would describe another run
        raise SystemExit(f"{run_dir} holds a finished run made by `{began_with}`, not `{shlex.join(command)}`; "
                         "move it away or pass another --runs-dir")
    return {"robot": robot, "mode": mode, "recipe": recipe, "seed": seed, "budget": budget,
            "frames": frames, "preset": preset, "metrics": rows["trained"],
            "zero_action": rows["zero-action"], "date": str(datetime.date.today()),
            # a run finished by an earlier invocation was made by a checkout this one cannot name
            "git": "earlier (reused run)" if reused else git_revision(), "machine": machine(),
            "episodes": episodes, "seconds": seconds,
            "command": began_with, "resumed": resumed}


# ------------------------------------------------------------------------------------ report
def metric_names(mode: str) -> tuple[str, ...]:
    return (*(ROOT_METRICS if mode == "root" else POSE_METRICS), "survival", "mean_survival_s")


def table_order(item) -> tuple:
    (robot, mode), _ = item
    return robot, ("root", "pose").index(mode)  # the paper's order: root-based mode first


def grouped(cells: dict, budget: str) -> dict:
    """(robot, mode) -> recipe -> list of metric dicts, plus a zero-action row per (robot, mode)."""
    out: dict = {}
    zero: dict = {}
    for cell in cells.values():
        if cell["budget"] != budget:
            continue
        table = out.setdefault((cell["robot"], cell["mode"]), {})
        table.setdefault(cell["recipe"], []).append(cell["metrics"])
        # Evaluation worlds depend on the seed only, so every recipe's zero-action row is the same.
        zero.setdefault((cell["robot"], cell["mode"]), {})[cell["seed"]] = cell["zero_action"]
    for key, by_seed in zero.items():
        out[key]["zero-action"] = list(by_seed.values())
    return out


def sample_std(values: np.ndarray) -> float:
    """The spread over seeds (ddof 1: a handful of seeds); 0 for a single one."""
    values = values[np.isfinite(values)]
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def evaluation(cell: dict) -> tuple[int, float]:
    """A cell's evaluation size (robots, seconds); cells before 2026-12-18 did not record it and
    were all evaluated on 32 x 10 s."""
    return cell.get("episodes", 32), cell.get("seconds", 10.0)


def provenance(cells: dict, budget: str, robot: str, mode: str) -> str:
    """Which code, machine and evaluation: the cells' git revisions and machines (recorded since
    2026-12-18), dates and evaluation sizes."""
    mine = [c for c in cells.values() if (c["budget"], c["robot"], c["mode"]) == (budget, robot, mode)]
    seen = lambda key: ", ".join(sorted({str(c.get(key, "not recorded")) for c in mine}))
    evaluations = sorted({evaluation(c) for c in mine})
    return (f"Cells run on {seen('date')}, at git {seen('git')}, on {seen('machine')}; evaluated on "
            + ", ".join(f"{n} robots x {t:g} s" for n, t in evaluations) + ".")


def markdown(cells: dict, budget: str) -> str:
    preset, frames = BUDGETS[budget]
    lines = [f"## Budget `{budget}`", "",
             f"Every recipe: preset `{preset}`, {frames:,} training frames per run (equal budgets), "
             "evaluated on clips held out from training: deterministic actions, the robots and "
             "seconds each table states, per seed; errors averaged over the frames a robot is up and "
             "its episode running (until the seconds end, or in pose mode its clip). Mean ± sample "
             "std over seeds; lower is better except "
             "survival (the fraction of robots that did not fall before their episode ended) and "
             "mean_survival_s (s). `zero-action` = the same robots with zero actions (the "
             "default-pose PD servo), for scale.", "",
             f"Reproduce: `python benchmarks/tracking.py --budget {budget}` (add `--robots`, "
             "`--modes`, `--recipes`, `--seeds` to choose cells; the command of every cell is in "
             "`cells.json`).", ""]
    for (robot, mode), table in sorted(grouped(cells, budget).items(), key=table_order):
        names = metric_names(mode)
        seeds = max(len(v) for k, v in table.items() if k != "zero-action")
        lines += [f"### {robot}, {mode} mode ({seeds} seeds)", "", provenance(cells, budget, robot, mode), "",
                  "| recipe | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        order = [r for r in (*RECIPES, "zero-action") if r in table]
        for recipe in order:
            runs = table[recipe]
            cols = []
            for name in names:
                values = np.array([r[name] for r in runs], dtype=float)
                cols.append(f"{np.nanmean(values):.3f} ± {sample_std(values):.3f}")
            lines.append(f"| {recipe} (n={len(runs)}) | " + " | ".join(cols) + " |")
        lines.append("")
    lines += [f"![tracking, budget {budget}](tracking-{budget}.png)", ""]
    return "\n".join(lines)


def plot(cells: dict, budget: str, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables = sorted(grouped(cells, budget).items(), key=table_order)
    width = max(len(metric_names(mode)) for (_, mode), _ in tables) if tables else 1
    fig, axes = plt.subplots(len(tables), width, figsize=(2.3 * width, 2.6 * len(tables)), squeeze=False)
    for row, ((robot, mode), table) in enumerate(tables):
        recipes = [r for r in (*RECIPES, "zero-action") if r in table]
        for col in range(width):
            ax = axes[row, col]
            names = metric_names(mode)
            if col >= len(names):
                ax.axis("off")
                continue
            values = [[r[names[col]] for r in table[recipe]] for recipe in recipes]
            ax.bar(range(len(recipes)), [np.nanmean(v) for v in values],
                   yerr=[sample_std(np.array(v, dtype=float)) for v in values], color=[f"C{i}" for i in range(len(recipes))],
                   capsize=3)
            ax.set_xticks(range(len(recipes)), recipes, rotation=60, ha="right", fontsize=7)
            ax.set_title(f"{robot} {mode}: {names[col]}", fontsize=8)
            ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, dpi=110, format="png")
    plt.close(fig)
    return path


def marl_eval_json(cells: dict, budget: str) -> dict:
    """BenchMARL's marl-eval schema: env -> task -> algorithm -> seed -> step / absolute metrics.
    Errors are reported as given (lower is better); ``survival`` as well."""
    out: dict = {}
    for cell in cells.values():
        if cell["budget"] != budget:
            continue
        task = out.setdefault(f"jaeger_marl_{cell['robot']}", {}).setdefault(cell["mode"], {})
        metrics = {k: [float(v)] for k, v in cell["metrics"].items()}
        task.setdefault(cell["recipe"], {})[f"seed_{cell['seed']}"] = {
            "absolute_metrics": metrics, "step_0": {"step_count": cell["frames"], **metrics}}
    return out


def report(cells: dict) -> None:
    """README.md with every budget on record; per budget a plot and a marl-eval JSON."""
    OUT.mkdir(parents=True, exist_ok=True)
    budgets = [b for b in BUDGETS if any(c["budget"] == b for c in cells.values())]
    sections = ["# Tracking benchmark and ablations", "",
                "The paper's root-mode and pose-mode tables and its two ablation tables, measured on this "
                "machine at the budgets below (rows = recipes). See docs/training.md for the recipes.", ""]
    for budget in budgets:  # the files the summary points at first, the summary last, each whole
        sections.append(markdown(cells, budget))
        with atomic_write(OUT / f"marl_eval-{budget}.json") as f:
            f.write(json.dumps(marl_eval_json(cells, budget), indent=1).encode())
        plot(cells, budget, OUT / f"tracking-{budget}.png")
    with atomic_write(OUT / "README.md") as f:
        f.write("\n".join(sections).encode())
    print("\n".join(sections))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", nargs="+", default=["h1"], choices=("h1", "h1_2"))
    parser.add_argument("--modes", nargs="+", default=["root", "pose"], choices=("root", "pose"))
    parser.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=RECIPES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--budget", default="budget", choices=sorted(BUDGETS))
    parser.add_argument("--runs-dir", default="runs/tracking")
    parser.add_argument("--episodes", type=positive_int, default=32)
    parser.add_argument("--seconds", type=positive_float, default=10.0)
    parser.add_argument("--report", action="store_true", help="only rebuild the tables and the plot")
    args = parser.parse_args()
    cells = load_cells()
    if not args.report:
        # Seed by seed, so a grid cut short still has every recipe at the same number of seeds.
        grid = [(r, m, rec, s) for s in args.seeds for r in args.robots for m in args.modes for rec in args.recipes]
        todo = [c for c in grid if cell_key(*c, args.budget) not in cells]
        # A table pools a budget's cells, so they must share one evaluation.
        other = sorted(k for k, c in cells.items() if c["budget"] == args.budget
                       and evaluation(c) != (args.episodes, args.seconds))
        if todo and other:
            robots, seconds = evaluation(cells[other[0]])
            raise SystemExit(f"{other[0]} ({len(other)} cells of budget {args.budget!r} on record) was "
                             f"evaluated on {robots} robots x {seconds:g} s, not {args.episodes} x "
                             f"{args.seconds:g} s; "
                             "pass the same --episodes and --seconds, or remove those cells from cells.json")
        print(f"{len(grid)} cells, {len(grid) - len(todo)} on record, {len(todo)} to run", flush=True)
        for i, cell in enumerate(todo, 1):
            print(f"[{i}/{len(todo)}]", flush=True)
            cells[cell_key(*cell, args.budget)] = run_cell(*cell, args.budget, Path(args.runs_dir),
                                                           args.episodes, args.seconds)
            save_cells(cells)
            report(cells)
    report(cells)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
