"""The metrics of a live session (mock motion capture through the emulated board) recomputed
from what the board sent: its telemetry as logged, against the paper's reference written here
(x* = 0.5 cos(2πt/25), y* = 0.5 sin(4πt/25), ψ* = 0), the steady window being the second half
of the running steps.

Skipped, with the reason, when QEMU, the emulator image or ``motioncapture`` is missing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import EMULATOR_MISSING, run_cli
from omniadrc import _native as n
from omniadrc.link.logfile import read_log

REASON = EMULATOR_MISSING
FLAGS = n.STATE_FLAGS


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_mock_mocap_metrics_are_those_of_the_boards_telemetry(tmp_path):
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    log = tmp_path / "mocap.jsonl"
    r = run_cli(["stream", "--port", "emulator", "--link-model", "ideal", "--source", "mocap",
                 "--system", "mock",
                 "--subject", "robot", "--duration", "2", "--log", str(log), "--json",
                 "--no-status"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # The answer to each pose (last one per pose, safety reports excluded) while running.
    by_pose = {}
    for rec in read_log(log).telemetry:
        m = rec["msg"]
        if m["state_flags"] & FLAGS["running"] and not m["state_flags"] & FLAGS["safety_report"]:
            by_pose[m["pose_seq"]] = m
    rows = sorted(by_pose.values(), key=lambda m: m["step"])
    assert len(rows) > 50
    ts = 0.005
    t = np.array([m["step"] * ts for m in rows])
    ref = np.column_stack([0.5 * np.cos(2 * math.pi * t / 25), 0.5 * np.sin(4 * math.pi * t / 25),
                           np.zeros_like(t)])
    err = np.array([m["estimate"] for m in rows]) - ref
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    steady = err[len(err) // 2:]
    assert out["steps"] == len(rows) and out["horizon_s"] == pytest.approx(len(rows) * ts)
    for key, e in (("rmse", err), ("rmse_steady", steady)):
        expected = np.sqrt(np.mean(e**2, axis=0))
        got = [out[key][a] for a in ("x", "y", "psi")]
        assert got == pytest.approx(expected, rel=1e-5, abs=1e-9), key
    for key, e in (("iae", err), ("iae_steady", steady)):
        got = [out[key][a] for a in ("x", "y", "psi")]
        assert got == pytest.approx(np.abs(e).sum(axis=0) * ts, rel=1e-5, abs=1e-9), key
    # The two halves differ by far more than the tolerance above (rel 1e-5) on some axis, so
    # a steady window computed over the first half would fail it. (Which axis and by how much
    # depends on where in the curve the 2 s fell: 0.1 % on x alone in one run.)
    first = np.sqrt(np.mean(err[: len(err) // 2] ** 2, axis=0))
    second = np.sqrt(np.mean(steady**2, axis=0))
    assert np.max(np.abs(first - second) / np.maximum(np.abs(second), 1e-9)) > 1e-4, (first, second)
    assert out["link"]["rejected"] == 0 and out["error_of"] == "board estimate"
