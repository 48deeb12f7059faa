"""Where a benchmark's numbers came from: the commit, whether the code differed from it, and the
machine."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent


# What a result depends on: the package (its agents/ and envs/ install as jaeger_marl.agents and
# jaeger_marl.envs, shipped weights included) and the benchmark scripts, not their results.
MEASURED = ("jaeger_marl", "agents", "envs", "benchmarks")


def git_revision() -> str:
    """Short HEAD, marked with the folders that have uncommitted changes since it."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, check=True,
                             capture_output=True, text=True).stdout.strip()
        status = ["git", "status", "--porcelain", "--", *MEASURED, ":(exclude)benchmarks/results"]
        changed = subprocess.run(status, cwd=HERE.parent, check=True, capture_output=True,
                                 text=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    folders = sorted({line[3:].split("/", 1)[0] for line in changed})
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
