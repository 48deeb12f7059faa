"""The benchmarks' command lines: a bad ``--out`` is refused before any work starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize("script", ["retargeting", "retargeting_gap", "throughput", "training", "deploy"])
def test_a_folder_as_out_is_refused_when_the_arguments_are_parsed(script, tmp_path):
    """A folder given for the results file used to fail only when the results were written, after
    minutes of work, losing them."""
    run = subprocess.run([sys.executable, str(BENCHMARKS / f"{script}.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert f"argument --out: {tmp_path} is a folder" in run.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written
