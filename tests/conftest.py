"""Shared helpers of the Python tests: every test drives the compiled core (omniadrc._native)."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, settings

from omniadrc.cli import main

# Property tests check what is accepted and refused, never how fast: on a loaded CI machine an
# example may take longer than hypothesis's 200 ms deadline or its generation budget, which
# must not fail the suite.
settings.register_profile(
    "omniadrc", deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("omniadrc")


def emulator_missing() -> str | None:
    """Why the emulated board cannot run here (``qemu-system-arm`` or the emulator image is
    missing: ``make firmware`` builds it; CI has both), or ``None``."""
    import shutil

    from omniadrc.link.emulator import EmulatorError, default_image

    if shutil.which("qemu-system-arm") is None:
        return "qemu-system-arm is not installed"
    try:
        default_image()
    except EmulatorError as exc:
        return str(exc)
    return None


#: Why the emulator tests are skipped here, or ``None`` when they run.
EMULATOR_MISSING = emulator_missing()
#: Marks a test that needs the emulated board (skipped, saying why, without it).
needs_emulator = pytest.mark.skipif(EMULATOR_MISSING is not None, reason=EMULATOR_MISSING or "")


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
