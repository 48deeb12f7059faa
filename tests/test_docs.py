"""The generated tables in docs/ match the code: regenerating them changes nothing."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.parametrize("script, page", [("gen_env_tables.py", "env.md"), ("gen_robot_tables.py", "robots.md"),
                                          ("gen_training_tables.py", "training.md")])
def test_generated_doc_tables_are_current(script, page, tmp_path):
    copy = tmp_path / page
    shutil.copy(DOCS / page, copy)
    subprocess.run([sys.executable, str(DOCS / script), "--update", str(copy)], check=True,
                   capture_output=True, cwd=DOCS)
    assert copy.read_text() == (DOCS / page).read_text(), (
        f"docs/{page} is stale: run python docs/{script} --update docs/{page}")
