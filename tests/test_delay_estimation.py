"""Online delay estimation on the shipped scenarios (docs/delay-estimation.md): the goals of
the README's table, measured and asserted, plus the command line. ``python
tests/test_delay_estimation.py`` prints the README table."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from omniadrc import simulate
from omniadrc.scenario import load_scenario

TOLERANCE_S = 0.01  # two samples at 200 Hz


def _last_rmse(run: dict[str, Any], seconds: float) -> float:
    """Position RMSE over the last ``seconds`` of a run, m."""
    t = run["t"]
    e = run["error"][t >= t[-1] - seconds + 1e-9]
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))


def _known(scenario: dict[str, Any], delay: float) -> dict[str, Any]:
    """The scenario with the delay known and fixed (no estimation)."""
    s = copy.deepcopy(scenario)
    del s["controller"]["delay_estimation"]
    s["controller"]["delay"] = delay
    return s


def _oracle(scenario: dict[str, Any]) -> dict[str, Any]:
    """The scenario with the controller told the plant's delay at every step."""
    s = copy.deepcopy(scenario)
    s["controller"]["delay_estimation"]["oracle"] = True
    s["controller"]["delay_estimation"]["probe_amplitude"] = 0.0
    return s


def _settled_after(run: dict[str, Any], truth: np.ndarray, start: float) -> float | None:
    """Seconds after ``start`` from which the estimate stays within the tolerance, or None."""
    t = run["t"]
    bad = np.nonzero((t >= start) & (np.abs(run["delay_estimate"] - truth) > TOLERANCE_S))[0]
    if len(bad) == 0:
        return 0.0
    if bad[-1] == len(t) - 1:
        return None
    return float(t[bad[-1] + 1] - start)


def goals() -> list[dict[str, Any]]:
    """One row per goal: scenario, what is measured, the value, the goal, met or not."""
    rows = []
    for name in ("unknown-delay", "unknown-delay-long-guess"):
        s = load_scenario(name)
        run = simulate(s)
        known = simulate(_known(s, 0.5))
        conv = run["metrics"]["delay_estimate"]["converged_at_s"]
        ratio = _last_rmse(run, 40.0) / _last_rmse(known, 40.0)
        rows.append(dict(scenario=name, measure="converged (±10 ms) at, s", value=conv,
                         goal="≤ 10", met=conv is not None and conv <= 10.0))
        rows.append(dict(scenario=name, measure="last-40 s RMSE / delay known", value=ratio,
                         goal="≤ 1.2", met=ratio <= 1.2))
    s = load_scenario("delay-step")
    run = simulate(s)
    truth = np.where(run["t"] < 40.0, 0.2, 0.5)
    settled = _settled_after(run, truth, 40.0)
    oracle = simulate(_oracle(s))
    ratio = _last_rmse(run, 40.0) / _last_rmse(oracle, 40.0)
    rows.append(dict(scenario="delay-step", measure="re-converged after the step, s",
                     value=settled, goal="≤ 5", met=settled is not None and settled <= 5.0))
    rows.append(dict(scenario="delay-step", measure="last-40 s RMSE / told the delay",
                     value=ratio, goal="≤ 1.2",
                     met=ratio <= 1.2 and not run["metrics"]["diverged"]))
    s = load_scenario("delay-drift")
    run = simulate(s)
    oracle = simulate(_oracle(s))
    ratio = _last_rmse(run, 90.0) / _last_rmse(oracle, 90.0)
    rows.append(dict(scenario="delay-drift", measure="RMSE after 10 s / told the delay",
                     value=ratio, goal="≤ 1.3", met=ratio <= 1.3))
    return rows


@pytest.fixture(scope="module")
def measured() -> list[dict[str, Any]]:
    return goals()


@pytest.mark.parametrize("index", range(7))
def test_goal_is_met(measured: list[dict[str, Any]], index: int) -> None:
    row = measured[index]
    assert row["met"], row


def test_estimation_off_is_the_fixed_delay_controller() -> None:
    # The same scenario without the table: no estimate metrics, the delay series constant.
    s = _known(load_scenario("unknown-delay"), 0.5)
    run = simulate(s)
    assert run["metrics"]["delay_estimate"] is None
    assert np.all(run["delay_estimate"] == np.float32(0.5))
    assert np.all(run["delay_confidence"] == 0.0)


def test_cli_estimates_and_logs(tmp_path) -> None:
    log = tmp_path / "run.csv"
    out = subprocess.run(
        [sys.executable, "-m", "omniadrc", "simulate", "--scenario", "paper-experiment-disturbed",
         "--predictor-terms", "2", "--predictor-outer-filter", "1", "--duration", "20",
         "--estimate-delay", "--tau", "0.5", "--tau-guess", "0.25", "--json", "--log", str(log)],
        capture_output=True, text=True, check=True,
    )
    d = json.loads(out.stdout)["delay_estimate"]
    assert abs(d["final_s"] - 0.5) <= TOLERANCE_S
    assert d["converged_at_s"] is not None and d["converged_at_s"] <= 10.0
    header = log.read_text().splitlines()[0].split(",")
    assert header[-2:] == ["delay_estimate", "delay_confidence"]
    bad = subprocess.run(
        [sys.executable, "-m", "omniadrc", "simulate", "--tau-guess", "0.3"],
        capture_output=True, text=True,
    )
    assert bad.returncode == 2 and "--estimate-delay" in bad.stderr


if __name__ == "__main__":
    for r in goals():
        v = "never" if r["value"] is None else f"{r['value']:.3g}"
        print(f"| {r['scenario']} | {r['measure']} | {v} | {r['goal']} | "
              f"{'yes' if r['met'] else 'no'} |")
