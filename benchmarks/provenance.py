"""Where a benchmark's numbers came from: the commit, and whether the package differed from it."""

from __future__ import annotations

import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent


def git_revision() -> str:
    """Short HEAD, marked when ``jaeger_marl/`` (code or shipped weights) has uncommitted changes."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, check=True,
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "jaeger_marl"], cwd=HERE.parent,
                               check=True, capture_output=True, text=True).stdout.strip()
        return rev + (" (jaeger_marl/ modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
