"""Style and types are part of the test run: ruff over the whole tree and mypy --strict over the
method and the contract (the configuration is pyproject's [tool.ruff] and [tool.mypy])."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_ruff_finds_nothing_in_the_tree() -> None:
    out = _run("ruff", "check", "--no-cache", ".")
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


@pytest.mark.slow
def test_mypy_strict_passes_on_the_method_and_the_contract() -> None:
    out = _run("mypy", "--no-incremental")
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "urtune/method" in (ROOT / "pyproject.toml").read_text()  # the strict scope is the method and the contract
