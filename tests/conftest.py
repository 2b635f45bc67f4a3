"""Shared helpers of the Python tests: every test drives the compiled core (omniadrc._native)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence

import pytest


def run_cli(args: Sequence[str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Runs ``python -m omniadrc ARGS`` (the installed console script's code) in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "omniadrc", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture
def cli():
    """The :func:`run_cli` helper as a fixture."""
    return run_cli
