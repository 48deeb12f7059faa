"""Where a benchmark's numbers came from: the commit, whether the code differed from it, the
machine, and how busy other processes kept it."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Optional

from jaeger_marl.cli_args import output_file

HERE = Path(__file__).resolve().parent


# What a result depends on: the package (its agents/ and envs/ install as jaeger_marl.agents and
# jaeger_marl.envs, shipped weights included) and the benchmark scripts, not their results.
MEASURED = ("jaeger_marl", "agents", "envs", "benchmarks")


# ``--out``'s argparse type: the markdown file a benchmark writes (its folder is made if missing).
# Checked when the arguments are parsed: a run takes minutes, and a folder given by mistake would
# otherwise only fail, its results lost, when they are written.
results_file = output_file("results.md")


def git_revision() -> str:
    """Short HEAD, marked with the folders that have uncommitted changes since it. Untracked
    links are not changes: a checkout that links ``jaeger_marl/agents`` and ``jaeger_marl/envs``
    to the top-level folders (as an editable install resolves them) runs the committed code."""
    root = HERE.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, check=True,
                             capture_output=True, text=True).stdout.strip()
        status = ["git", "status", "--porcelain", "--", *MEASURED, ":(exclude)benchmarks/results"]
        changed = subprocess.run(status, cwd=root, check=True, capture_output=True,
                                 text=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    changed = [line[3:] for line in changed
               if not (line.startswith("??") and (root / line[3:].rstrip("/")).is_symlink())]
    folders = sorted({path.split("/", 1)[0] for path in changed})
    return rev + (f" ({', '.join(f + '/' for f in folders)} modified)" if folders else "")


def machine() -> str:
    """The CPU model and how many cores this process may use."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu}, {os.cpu_count()} logical cores ({usable} usable)"


class LoadMeter:
    """How many cores *other* processes kept busy between construction and :meth:`cores`.

    Why: on a shared machine a throughput number is only meaningful next to the load it was
    measured under; this reads /proc/stat (all CPU time) minus this process's own CPU time.
    """

    def __init__(self):
        self._start = self._sample()

    @staticmethod
    def _sample() -> Optional[tuple[float, float, float]]:
        try:
            fields = [float(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        except (OSError, ValueError):
            return None
        busy = sum(fields[:3]) + sum(fields[5:8])  # user nice system, irq softirq steal
        own = sum(os.times()[:2])
        return busy / os.sysconf("SC_CLK_TCK"), own, time.perf_counter()

    def cores(self) -> Optional[float]:
        end = self._sample()
        if self._start is None or end is None:
            return None
        (b0, o0, t0), (b1, o1, t1) = self._start, end
        return max(0.0, ((b1 - b0) - (o1 - o0)) / max(t1 - t0, 1e-9))


def wait_for_quiet(threshold: float, timeout: float) -> Optional[float]:
    """Wait (at most ``timeout`` s) until other processes use fewer than ``threshold`` cores over a
    one-second window; returns the last window's load. Why: on a shared machine a timing taken
    while someone else's tests run says nothing about the code."""
    deadline, told = time.perf_counter() + timeout, False
    while True:
        meter = LoadMeter()
        time.sleep(1.0)
        load = meter.cores()
        if load is None or load < threshold or time.perf_counter() >= deadline:
            return load
        if not told:
            print(f"  waiting for other processes ({load:.2f} cores busy) to quieten down...",
                  flush=True)
            told = True
