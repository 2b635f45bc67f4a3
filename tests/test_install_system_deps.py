"""``scripts/install-system-deps.sh`` (run by ``make demo`` and ``make test``): silent when
everything is present, one line naming the packages and the reason when it cannot install."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "scripts" / "install-system-deps.sh"


def _run(path: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [shutil.which("bash") or "/bin/bash", str(SCRIPT)], capture_output=True, text=True,
        env={"PATH": path, "HOME": os.environ.get("HOME", "/")}, timeout=60, check=False,
    )


@pytest.mark.skipif(
    not all(shutil.which(t) for t in ("qemu-system-arm", "ld.lld", "llvm-objcopy")),
    reason="the system dependencies are not all installed here",
)
def test_silent_and_successful_when_everything_is_present():
    r = _run(os.environ["PATH"])
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")


@pytest.mark.parametrize("has_apt", [False, True])
def test_one_clear_line_when_it_cannot_install(tmp_path, has_apt):
    """A PATH with no QEMU, lld or llvm: without apt-get, or as a user without sudo."""
    for tool in ("id", "tail", "grep", "env", "cat"):
        (tmp_path / tool).symlink_to(shutil.which(tool))
    if has_apt:
        (tmp_path / "apt-get").write_text("#!/bin/sh\nexit 0\n")
        (tmp_path / "apt-get").chmod(0o755)
        (tmp_path / "id").unlink()
        (tmp_path / "id").write_text("#!/bin/sh\necho 1000\n")  # not root
        (tmp_path / "id").chmod(0o755)
    r = _run(str(tmp_path))
    assert r.returncode == 1 and r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("install-system-deps: error: cannot install qemu-system-arm lld llvm")
    reason = "not root and sudo is not installed" if has_apt else "no apt-get on this system"
    assert reason in line and "apt-get install -y qemu-system-arm lld llvm" in line
