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


def test_git_revision_marks_changed_folders_but_not_untracked_links(tmp_path, monkeypatch):
    """A checkout that links jaeger_marl/agents to agents/ runs the committed code; an untracked
    module or an edit is a change."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import provenance
    finally:
        sys.path.remove(str(BENCHMARKS))
    git = lambda *args: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                                       cwd=tmp_path, check=True, capture_output=True)
    for path in ("jaeger_marl/core.py", "agents/policy.py", "benchmarks/bench.py"):
        (tmp_path / path).parent.mkdir(exist_ok=True)
        (tmp_path / path).write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "first")
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, check=True,
                         capture_output=True, text=True).stdout.strip()
    monkeypatch.setattr(provenance, "HERE", tmp_path / "benchmarks")
    (tmp_path / "jaeger_marl" / "agents").symlink_to("../agents")
    assert provenance.git_revision() == rev
    (tmp_path / "jaeger_marl" / "extra.py").write_text("y = 2\n")
    (tmp_path / "agents" / "policy.py").write_text("x = 2\n")
    assert provenance.git_revision() == f"{rev} (agents/, jaeger_marl/ modified)"


@pytest.mark.parametrize("script, option", [("training", "--batches"), ("training", "--worlds"),
                                            ("deploy", "--rounds"), ("deploy", "--steps"),
                                            ("learning", "--minutes"), ("distillation", "--frames"),
                                            ("tracking", "--episodes"), ("tracking", "--seconds")])
def test_non_positive_sizes_are_refused_when_the_arguments_are_parsed(script, option, tmp_path):
    """They failed after minutes of work (a division by zero, an empty min) or, for
    learning.py --minutes 0, started a run without a time limit."""
    run = subprocess.run([sys.executable, str(BENCHMARKS / f"{script}.py"), option, "0"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert f"argument {option}: expected a" in run.stderr and "got 0" in run.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written
