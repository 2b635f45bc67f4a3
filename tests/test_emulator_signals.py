"""No QEMU is left behind: ``omniadrc emulate`` stopped by SIGTERM, SIGHUP, Ctrl-C (SIGINT) or
killed outright (SIGKILL, as a crash) leaves no QEMU process and frees the link port.

QEMU is found by its process id (printed by ``emulate`` and checked to be a child of the
``omniadrc`` process running ``qemu-system-arm``), never by name."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import EMULATOR_MISSING

REASON = EMULATOR_MISSING


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live (not zombie) process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _ppid(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
@pytest.mark.parametrize(
    "signum,status",
    [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGHUP, 128 + signal.SIGHUP),
     (signal.SIGINT, 0), (signal.SIGKILL, -signal.SIGKILL)],
    ids=["SIGTERM", "SIGHUP", "Ctrl-C", "SIGKILL"],
)
def test_emulate_leaves_no_qemu_behind(signum, status):
    proc = subprocess.Popen(
        [sys.executable, "-m", "omniadrc", "emulate"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )
    qemu = None
    try:
        line = proc.stdout.readline()
        match = re.search(r"socket://127\.0\.0\.1:(\d+) .*qemu pid (\d+)", line)
        assert match, line + proc.stderr.read() if proc.poll() is not None else line
        port, qemu = int(match.group(1)), int(match.group(2))
        while "press Ctrl-C" not in line:  # the loop that waits for the signal has begun
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
        assert _alive(qemu) and _ppid(qemu) == proc.pid
        assert "qemu-system-arm" in Path(f"/proc/{qemu}/cmdline").read_text()
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
        proc.send_signal(signum)
        assert proc.wait(timeout=10) == status, proc.stderr.read()
        deadline = time.monotonic() + 5
        while _alive(qemu) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(qemu), f"QEMU {qemu} still runs after {signal.Signals(signum).name}"
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if qemu is not None and _alive(qemu) and _ppid(qemu) in (proc.pid, 1):
            os.kill(qemu, signal.SIGKILL)  # only the QEMU this test started
        for stream in (proc.stdout, proc.stderr):
            stream.close()
