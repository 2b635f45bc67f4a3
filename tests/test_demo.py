"""``omniadrc demo`` (what ``make demo`` runs), shortened with ``--quick``: the firmware in the
emulator against ``simulate``, the reproduction, the delay table; and without the emulator."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

import omniadrc
from conftest import EMULATOR_MISSING, run_cli
from omniadrc.link.emulator import IMAGE_ENV

REASON = EMULATOR_MISSING


def _demo(out: Path):
    return run_cli(["demo", "--quick", "--no-progress", "--out", str(out)])


def _quick_stream_scenario():
    """The demo's quick stream scenario, built here by hand: paper-experiment, τ = 0.2 s (the
    plant's delay follows), 4 s."""
    sc = omniadrc.load_scenario("paper-experiment")
    sc["controller"]["delay"] = 0.2
    sc["run"]["duration"] = 4.0
    return omniadrc.validate_scenario(sc)


def _comparison(out: Path) -> list[dict[str, str]]:
    with open(out / "stream" / "stream_vs_simulate.csv") as fh:
        return list(csv.DictReader(fh))


def _simulation_parts_ran(out: Path) -> None:
    report = (out / "reproduce" / "report.md").read_text()
    assert "### Table 3" in report and "**Figure 4**" in report
    assert (out / "delays" / "largest_tracked_delay.md").is_file()
    assert (out / "stream" / "simulate_paper-experiment_tau0.2.png").stat().st_size > 10_000
    rows = _comparison(out)
    # The simulate column is the simulator's run of the same scenario, metric by metric.
    ref = omniadrc.simulate(_quick_stream_scenario())["metrics"]
    names = {"RMSE": "rmse", "IAE": "iae", "peak |e|": "peak", "RMSE steady": "rmse_steady"}
    assert [(r["metric"], r["axis"]) for r in rows] == [
        (m, a) for m in names for a in ("x", "y", "psi")
    ]
    for r in rows:
        assert float(r["simulate"]) == pytest.approx(ref[names[r["metric"]]][r["axis"]],
                                                     rel=1e-12), r
    assert ref["rmse"]["x"] > 0.01 and not ref["diverged"]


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
    from omniadrc.link.logfile import log_to_run, read_log

    logged = log_to_run(read_log(stream / "stream.jsonl"))
    assert len(logged["t"]) == 800 and logged["t"][-1] == pytest.approx(3.995)
    for name in ("stream_vs_simulate.md", "stream.jsonl", "report.md", "sweep.png"):
        assert name in r.stdout


@pytest.mark.parametrize("missing", ["image", "qemu"])
def test_demo_without_the_emulator_says_how_to_get_it_and_fails_at_the_end(
    tmp_path, monkeypatch, missing
):
    out = tmp_path / "demo"
    if missing == "image":
        monkeypatch.setenv(IMAGE_ENV, str(tmp_path / "no-such-image.elf"))
        hint = "make firmware"
    else:  # a PATH without qemu-system-arm
        monkeypatch.setenv("PATH", str(Path(sys.executable).parent))
        hint = "apt-get install qemu-system-arm"
    r = _demo(out)
    assert r.returncode == 1
    assert hint in r.stdout and hint in r.stderr
    assert "skipped" in r.stdout and "Traceback" not in r.stderr
    # The simulation parts still ran, and the firmware column is empty.
    _simulation_parts_ran(out)
    assert all(row["firmware_qemu"] == "" for row in _comparison(out))
    assert "[4/4]" in r.stdout and "files written" in r.stdout
