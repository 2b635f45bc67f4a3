"""``omniadrc demo`` (what ``make demo`` runs), shortened with ``--quick``: the firmware in the
emulator against ``simulate``, the reproduction, the delay table; and without the emulator."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from omniadrc.link.emulator import IMAGE_ENV, EmulatorError, default_image


def _emulator_reason() -> str | None:
    if shutil.which("qemu-system-arm") is None:
        return "qemu-system-arm is not installed"
    try:
        default_image()
    except EmulatorError as exc:
        return str(exc)
    return None


REASON = _emulator_reason()


def _demo(out: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "omniadrc", "demo", "--quick", "--no-progress", "--out",
         str(out)],
        capture_output=True, text=True, timeout=600, check=False,
        env={**os.environ, **(env or {})},
    )


def _comparison(out: Path) -> list[dict[str, str]]:
    with open(out / "stream" / "stream_vs_simulate.csv") as fh:
        return list(csv.DictReader(fh))


def _simulation_parts_ran(out: Path) -> None:
    report = (out / "reproduce" / "report.md").read_text()
    assert "### Table 3" in report and "**Figure 4**" in report
    assert (out / "delays" / "largest_tracked_delay.md").is_file()
    assert (out / "stream" / "simulate_paper-experiment_tau0.2.png").stat().st_size > 10_000
    rows = _comparison(out)
    assert len(rows) == 12 and all(float(r["simulate"]) >= 0 for r in rows)


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_demo_quick_runs_the_firmware_in_the_emulator_and_compares_with_simulate(tmp_path):
    out = tmp_path / "demo"
    r = _demo(out)
    assert r.returncode == 0, r.stderr
    for part in ("[1/4]", "[2/4]", "[3/4]", "[4/4]", "files written"):
        assert part in r.stdout, part
    assert "QEMU netduinoplus2 booted" in r.stdout
    _simulation_parts_ran(out)
    rows = _comparison(out)
    # Same scenario, same core code (f32 on the board): close, not necessarily bit-equal.
    for row in rows:
        f, s = float(row["firmware_qemu"]), float(row["simulate"])
        assert f == pytest.approx(s, rel=1e-3, abs=1e-7), row
        assert float(row["difference"]) == pytest.approx(f - s, abs=1e-12)
    stream = out / "stream"
    assert (stream / "stream_paper-experiment_tau0.2.png").stat().st_size > 10_000
    assert (stream / "stream.jsonl").stat().st_size > 1000
    for name in ("stream_vs_simulate.md", "stream.jsonl", "report.md", "sweep.png"):
        assert name in r.stdout


@pytest.mark.parametrize("missing", ["image", "qemu"])
def test_demo_without_the_emulator_says_how_to_get_it_and_fails_at_the_end(tmp_path, missing):
    out = tmp_path / "demo"
    if missing == "image":
        env, hint = {IMAGE_ENV: str(tmp_path / "no-such-image.elf")}, "make firmware"
    else:  # a PATH without qemu-system-arm
        env, hint = {"PATH": str(Path(sys.executable).parent)}, "apt-get install qemu-system-arm"
    r = _demo(out, env)
    assert r.returncode == 1
    assert hint in r.stdout and hint in r.stderr
    assert "skipped" in r.stdout and "Traceback" not in r.stderr
    # The simulation parts still ran, and the firmware column is empty.
    _simulation_parts_ran(out)
    assert all(row["firmware_qemu"] == "" for row in _comparison(out))
    assert "[4/4]" in r.stdout and "files written" in r.stdout
