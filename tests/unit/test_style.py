"""ruff governs the code (DESIGN.md, "Quality habits"): the lint rules of pyproject.toml pass and
the formatter would change nothing."""

import subprocess
import sys

import pytest
from helpers import ROOT

PATHS = ["warpknee", "kernels", "tests", "examples"]


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]])
def test_ruff_finds_nothing(command):
    run = subprocess.run([sys.executable, "-m", "ruff", *command, *PATHS], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
