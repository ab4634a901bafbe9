"""The code passes ``ruff check`` and ``ruff format --check`` (configured in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from problems import REPO_ROOT

PATHS = ("trajopt", "tests", "benchmarks", "notebooks")


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=["check", "format"])
def test_ruff(command: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ruff", *command, *PATHS],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
