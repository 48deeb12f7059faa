"""Packaging: light imports, the wheel's layout, and the command line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from jaeger_marl.cli import main

REPO = Path(__file__).resolve().parents[1]


def run_python(python, code: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``code`` in a clean interpreter: no PYTHONPATH, away from the checkout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run([str(python), "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_simulation_stack_does_not_import_torch(tmp_path):
    code = """
import sys
import numpy as np
import jaeger_marl, jaeger_marl.robots, jaeger_marl.sim
from jaeger_marl.robots import get_robot
from jaeger_marl.sim import BatchSim, Randomization
robot = get_robot("h1")
sim = BatchSim(robot, 2, randomization=Randomization(), seed=0)
sim.step(np.tile(robot.default_pose, (2, 1)))
assert np.isfinite(sim.qpos).all()
sim.close()
heavy = sorted(m for m in ("torch", "torchrl", "tensordict") if m in sys.modules)
print("HEAVY=" + ",".join(heavy))
print("DONE")
"""
    proc = run_python(sys.executable, code, tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[-1] == "DONE", proc.stdout
    assert "HEAVY=" in lines, f"torch (or its stack) was imported: {proc.stdout}"


def _build_wheel(src: Path, out: Path) -> Path:
    """pip's in-venv build; ``python -m build`` if the venv lacks pip's build backend pieces."""
    attempts = [
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(src)],
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(src)],
    ]
    logs = []
    for cmd in attempts:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        wheels = sorted(out.glob("jaeger_marl-*.whl"))
        if proc.returncode == 0 and wheels:
            return wheels[-1]
        logs.append(f"$ {' '.join(cmd)}\n{proc.stdout}\n{proc.stderr}")
    pytest.fail("could not build the wheel:\n" + "\n".join(logs))


def test_wheel_installs_subpackages_under_jaeger_marl(tmp_path):
    # Build from a copy: an in-tree build leaves build/ in the checkout, and a stale build/lib
    # can ship files that no longer exist in the source.
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", "runs", ".venv", "tests"))
    wheel = _build_wheel(src, tmp_path / "dist")

    names = zipfile.ZipFile(wheel).namelist()
    assert "jaeger_marl/envs/__init__.py" in names
    assert "jaeger_marl/agents/__init__.py" in names
    assert "jaeger_marl/robots/__init__.py" in names and "jaeger_marl/sim/__init__.py" in names
    stray = [n for n in names if n.startswith(("envs/", "agents/"))]
    assert not stray, f"top-level packages in the wheel: {stray}"
    top_level = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
    assert zipfile.ZipFile(wheel).read(top_level).decode().split() == ["jaeger_marl"]

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True, timeout=120)
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    proc = subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    code = """
import importlib.util, sys, sysconfig
import jaeger_marl, jaeger_marl.envs, jaeger_marl.agents
print("FILE=" + jaeger_marl.__file__)
print("SITE=" + sysconfig.get_paths()["purelib"])
print("NUMPY=" + str(importlib.util.find_spec("numpy") is not None))
print("LOADED=" + ",".join(sorted(m for m in ("numpy", "mujoco") if m in sys.modules)))
"""
    proc = run_python(python, code, tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    site = Path(out["SITE"])
    assert Path(out["FILE"]).resolve().is_relative_to(site.resolve()), out  # the wheel, not the checkout
    assert out["NUMPY"] == "False"  # a bare venv: the lazy subpackages really need no numpy
    assert out["LOADED"] == ""
    assert (site / "jaeger_marl" / "envs" / "__init__.py").is_file()
    assert (site / "jaeger_marl" / "agents" / "__init__.py").is_file()
    for name in ("envs", "agents"):
        assert not (site / name).exists() and not (site / f"{name}.py").exists(), name

    script = venv / ("Scripts/jaeger-marl.exe" if os.name == "nt" else "bin/jaeger-marl")
    proc = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "simulate" in proc.stdout


def test_cli_simulate_reports_throughput(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--robot", "h1", "--worlds", "2", "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    assert any("policy steps/s" in line for line in out.splitlines()), out
    assert "10 policy steps" in out  # 0.2 s at 20 ms per policy step


def test_cli_rejects_zero_worlds_when_parsing(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--worlds", "0"])
    captured = capsys.readouterr()
    assert exit_.value.code == 2 and "--worlds: expected a number >= 1" in captured.err
    assert "policy steps/s" not in captured.out


def test_ctrl_c_is_one_line_and_exit_status_130(monkeypatch, capsys):
    import jaeger_marl.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_simulate", interrupted)
    assert main(["simulate"]) == 130
    assert capsys.readouterr().err == "jaeger-marl: interrupted\n"


@pytest.mark.parametrize("command", [["train"], ["eval", "x.pt"], ["play", "x.pt"], ["export", "x.pt"],
                                     ["distill", "--root", "a.pt", "--pose", "b.pt"]])
def test_learning_commands_without_the_train_extra_say_so_in_one_line(monkeypatch, capsys, command):
    import importlib.util

    from jaeger_marl.agents import cli as learning_cli

    real = importlib.util.find_spec
    monkeypatch.setattr(learning_cli.importlib.util, "find_spec",
                        lambda name, *a: None if name == "torchrl" else real(name, *a))
    assert main(command) == 2
    assert f"jaeger-marl {command[0]} needs the [train] extra (missing torchrl)" in capsys.readouterr().err
