"""Shared helpers of the Python tests: every test drives the compiled core (omniadrc._native)."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import pytest

from omniadrc.cli import main


@dataclass
class CliResult:
    """What one call of the command line gave: exit status and both output streams."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def run_cli(args: Sequence[str]) -> CliResult:
    """Runs the ``omniadrc`` entry point (:func:`omniadrc.cli.main`) in this process, the
    console script's code without a new interpreter per call, capturing stdout, stderr and the
    exit status (``SystemExit`` from ``--help``/``--version`` included)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return CliResult(list(args), int(code), out.getvalue(), err.getvalue())


def run_cli_process(args: Sequence[str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Runs ``python -m omniadrc ARGS`` in a new interpreter (for what needs its own process:
    signals, environment, exit on a crash)."""
    return subprocess.run(
        [sys.executable, "-m", "omniadrc", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture
def cli():
    """The in-process :func:`run_cli` helper as a fixture."""
    return run_cli
