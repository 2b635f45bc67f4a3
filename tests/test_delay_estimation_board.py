"""The online delay estimator on the board (``docs/delay-estimation.md``, "On the board"):
the estimation settings travel in ``SetConfig``, the board's supervisor runs the estimating
controller, its telemetry carries the estimate and its confidence, and a lockstep session
matches ``simulate``. The matching run uses the in-process board (``hostboard://``, the
supervisor's own code); one short run checks that the emulated firmware reports it too."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import needs_emulator, run_cli
from omniadrc import _native as n
from omniadrc.link import keys
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

#: Plant delay 0.5 s, the controller's first guess 0.25 s, on the disturbed experiment.
ESTIMATING = ("--scenario", "paper-experiment-disturbed", "--tau", "0.5", "--estimate-delay",
              "--tau-guess", "0.25")
TS = 0.005


def running_telemetry(log_path) -> list[dict]:
    """The telemetry of the running steps in a session log, by step."""
    rows = [json.loads(line) for line in log_path.read_text().splitlines()]
    running = n.STATE_FLAGS["running"]
    report = n.STATE_FLAGS["safety_report"]
    tel = {
        r["msg"]["step"]: r["msg"] for r in rows
        if r.get("kind") == "rx" and r["msg"]["type"] == "telemetry"
        and r["msg"]["state_flags"] & running and not r["msg"]["state_flags"] & report
    }
    return [tel[k] for k in sorted(tel)]


def test_a_lockstep_stream_with_delay_estimation_matches_simulate(tmp_path):
    key = keys.generate(tmp_path / "link.key")
    log = tmp_path / "run.jsonl"
    duration = "6"
    p = run_cli(["stream", "--port", f"hostboard://est?key={key}", "--key", str(key),
                 "--source", "sim", *ESTIMATING, "--duration", duration, "--json",
                 "--no-status", "--log", str(log)])
    assert p.returncode == 0, p.stderr
    ours = json.loads(p.stdout)
    sc = validate_scenario(apply_overrides(
        load_scenario("paper-experiment-disturbed"), tau=0.5, estimate_delay=True,
        tau_guess=0.25, duration=float(duration)))
    sim = n.simulate(sc)
    ref = sim["metrics"]
    assert ours["horizon_s"] == ref["horizon_s"] == 6.0 and not ours["diverged"]
    for metric in ("rmse", "iae", "peak", "rmse_steady", "effort", "effort_steady"):
        for axis in ("x", "y", "psi"):
            assert ours[metric][axis] == pytest.approx(ref[metric][axis], rel=1e-3, abs=1e-7), (
                metric, axis)
    assert ours["effort"]["x"] > 0.0
    # The summary of the board's estimate, scored as simulate scores its own.
    mine, theirs = ours["delay_estimate"], ref["delay_estimate"]
    assert mine["final_s"] == pytest.approx(theirs["final_s"], abs=1e-5)
    assert mine["converged_at_s"] == pytest.approx(theirs["converged_at_s"], abs=1e-9)
    assert mine["max_error_s"] == pytest.approx(theirs["max_error_s"], abs=1e-5)
    assert mine["converged_at_s"] < 5.0
    # The telemetry's estimate follows simulate's step by step, from the guess to the truth.
    tel = running_telemetry(log)
    assert len(tel) == len(sim["t"]) == 1200
    board = np.array([m["delay_estimate"] for m in tel])
    confidence = np.array([m["delay_confidence"] for m in tel])
    np.testing.assert_allclose(board, sim["delay_estimate"], atol=1e-5)
    np.testing.assert_allclose(confidence, sim["delay_confidence"], atol=1e-4)
    assert board[0] == pytest.approx(0.25)
    converged = np.flatnonzero(np.abs(board - 0.5) > 2 * TS)
    assert converged[-1] * TS < 5.0, "the estimate stays within 2 samples of 0.5 s after 5 s"
    assert 0.0 <= confidence.min() and confidence.max() <= 1.0 and confidence[-1] > 0.5


def test_the_board_refuses_the_oracle():
    sc = validate_scenario(apply_overrides(load_scenario("paper-experiment-disturbed"),
                                           tau=0.5, estimate_delay=True, tau_guess=0.25))
    sc["controller"]["delay_estimation"]["oracle"] = True
    with pytest.raises(ValueError, match=r"controller\.delay_estimation\.oracle.*simulation only"):
        n.board_setup(sc)


@needs_emulator
def test_the_emulated_board_reports_its_delay_estimate(tmp_path):
    log = tmp_path / "run.jsonl"
    p = run_cli(["stream", "--port", "emulator", "--link-model", "ideal", "--source", "sim",
                 *ESTIMATING, "--duration", "1.5", "--json", "--no-status", "--log", str(log)])
    assert p.returncode == 0, p.stderr
    tel = running_telemetry(log)
    assert len(tel) == 300
    # The firmware runs the estimating controller: its estimate and confidence are
    # simulate's step by step (the confidence rises after about one score window; a fixed
    # delay would report confidence 0 throughout).
    sc = validate_scenario(apply_overrides(
        load_scenario("paper-experiment-disturbed"), tau=0.5, estimate_delay=True,
        tau_guess=0.25, duration=1.5))
    sim = n.simulate(sc)
    confidence = np.array([m["delay_confidence"] for m in tel])
    assert confidence.max() > 0.5
    np.testing.assert_allclose(confidence, sim["delay_confidence"], atol=1e-4)
    np.testing.assert_allclose([m["delay_estimate"] for m in tel], sim["delay_estimate"],
                               atol=1e-5)
