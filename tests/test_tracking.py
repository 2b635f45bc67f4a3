"""Issue 10: the clean start, the automatic predictor, the floor and effort, mismatch sweeps,
``omniadrc tune`` on Dask, and the same settings on the board."""

from __future__ import annotations

import csv
import json
import math
from typing import Any

import numpy as np
import pytest

from conftest import needs_emulator
from omniadrc import _native
from omniadrc.commands import tune
from omniadrc.link.session import StreamOptions, board_config
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario, with_mismatch


def test_lab_disturbed_starts_cleanly_and_reports_floor_and_effort(cli):
    r = cli(["simulate", "--scenario", "lab-disturbed", "--tau", "0.3", "--duration", "30",
             "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert not out["diverged"]
    # The reference begins at the robot: no start transient in the whole-run error.
    assert out["rmse"]["x"] < 4.2e-3 and out["rmse"]["y"] < 7.2e-3, out["rmse"]
    # σ √(τ³/3) for σ = 0.003 m/s/√s at τ = 0.3 s.
    assert out["floor"] == pytest.approx({"x": 0.003 * math.sqrt(0.3**3 / 3)} | {
        "y": 0.003 * math.sqrt(0.3**3 / 3)})
    assert set(out["effort"]) == {"x", "y", "psi"} and all(v > 0 for v in out["effort"].values())
    assert out["predictor"]["mode"] == "auto"
    # The paper's start (printed estimate, curve from t = 0) is far worse over the whole run.
    paper = cli(["simulate", "--scenario", "paper-experiment-disturbed", "--tau", "0.3",
                 "--duration", "30", "--json"])
    assert json.loads(paper.stdout)["rmse"]["y"] > 3 * out["rmse"]["y"]
    # No random walk: the floor is zero.
    r = cli(["simulate", "--scenario", "paper-experiment", "--duration", "2", "--json"])
    assert json.loads(r.stdout)["floor"] == {"x": 0.0, "y": 0.0}


def test_auto_predictor_keeps_p5_from_breaking_where_the_paper_series_does():
    base = apply_overrides(load_scenario("lab-disturbed"), tau=0.5, duration=40)
    runs = [validate_scenario(apply_overrides(base, order=5, predictor=mode))
            for mode in ("auto", "taylor")]
    auto, taylor = _native.simulate_batch(runs)
    assert not auto["diverged"] and auto["rmse_steady"]["x"] < 0.02
    assert taylor["diverged"] or taylor["rmse_steady"]["x"] > 5 * auto["rmse_steady"]["x"]


def test_mismatch_moves_only_the_plant_and_sweep_plots_against_the_ratio(cli, tmp_path):
    s = validate_scenario(apply_overrides(load_scenario("lab-disturbed"), tau=0.5))
    m = with_mismatch(s, 0.3)
    assert m["controller"]["delay"] == 0.5
    assert m["plant"]["delay"]["nominal"] == pytest.approx(0.65)
    assert m["plant"]["delay"]["kind"] == "jitter"
    with pytest.raises(ValueError, match="mismatch"):
        with_mismatch(s, -1.5)
    r = cli(["sweep", "--scenario", "lab-disturbed", "--controllers", "proposed", "--tau", "0.2",
             "--mismatch=-0.3,0,0.3", "--duration", "10", "--no-search",
             "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert [float(row["plant_ratio"]) for row in rows] == [0.7, 1.0, 1.3]
    assert (tmp_path / "sweep.png").stat().st_size > 0


def test_sweep_applies_the_scenario_options_it_takes(cli, tmp_path):
    """``sweep`` takes ``simulate``'s scenario options (the predictor's, ``--start``,
    ``--error-prediction``, ``--command-filter``) and applies them at every point: a grid
    point is the ``simulate`` run with the same options (they used to be accepted and
    ignored)."""
    common = ["--scenario", "lab-disturbed", "--duration", "10"]
    opts = ["--error-prediction", "in-flight", "--command-filter", "5",
            "--predictor-oscillator", "0.3", "--start", "curve"]
    r = cli(["sweep", *common, "--controllers", "proposed", "--tau", "0.3", "--no-search",
             "--out", str(tmp_path), *opts])
    assert r.returncode == 0, r.stderr
    row = list(csv.DictReader(open(tmp_path / "sweep.csv")))[0]
    sim = json.loads(cli(["simulate", *common, "--tau", "0.3", "--json", *opts]).stdout)
    assert float(row["rmse_steady_y"]) == pytest.approx(sim["rmse_steady"]["y"], rel=1e-9)
    for option in range(0, len(opts), 2):  # each option on its own changes the run
        plain = json.loads(cli(["simulate", *common, "--tau", "0.3", "--json",
                                *opts[:option], *opts[option + 2:]]).stdout)
        assert plain["rmse"]["y"] != pytest.approx(sim["rmse"]["y"], rel=1e-3), opts[option]


def test_the_board_gets_the_automatic_predictor_and_the_blended_start():
    lab = validate_scenario(load_scenario("lab-disturbed"))
    config = board_config(lab, StreamOptions())
    # `auto` is resolved on the host by the core's rule and sent as what the simulator runs.
    auto = _native.predictor_settings(lab)
    p = config["extended_states"]
    assert [min(q, p) for q in config["predictor"]["terms"]] == auto["terms"]
    assert config["predictor"]["filter_bandwidth"] == pytest.approx(auto["filter"])
    assert config["predictor"]["outer_bandwidth"] == pytest.approx(auto["outer_filter"])
    taylor = ([p] * 3, [0.0] * 3, [0.0] * 3)
    assert (auto["terms"], auto["filter"], auto["outer_filter"]) != taylor, "not the paper's"
    assert config["blend_start"] == pytest.approx(
        {k: float(v) for k, v in lab["start"].items() if k != "reference"} | {})
    paper = validate_scenario(load_scenario("paper-experiment-disturbed"))
    config = board_config(paper, StreamOptions())
    assert config["extended_states"] == 5 and config["blend_start"] is None
    assert config["predictor"]["filter_bandwidth"] == [0.0, 0.0, 0.0]
    # The one setting only a simulation can have is refused by name.
    lab["controller"]["delay_estimation"] = {"oracle": True}
    with pytest.raises(ValueError, match=r"controller\.delay_estimation\.oracle"):
        board_config(validate_scenario(lab), StreamOptions())


@pytest.mark.parametrize("extra", [
    (), ("--error-prediction", "in-flight"),
    ("--error-prediction", "in-flight", "--predictor-oscillator", "0.3"),
    ("--error-prediction", "in-flight", "--command-filter", "5"),
])
def test_lab_disturbed_streamed_to_the_board_matches_simulate(cli, tmp_path, extra):
    """The shipped default scenario (automatic predictor, blended start) on the board's own
    code (``hostboard://``, the firmware's supervisor in process), in lockstep: the same
    run as ``simulate``, metric for metric."""
    # In lockstep the plant can only add delay to the board's: lab-disturbed without its
    # link jitter (which can be shorter than τ), everything else as shipped.
    lab = load_scenario("lab-disturbed")
    del lab["plant"]["delay"]
    path = tmp_path / "lab-steady-link.toml"
    path.write_text(_native.scenario_to_toml(validate_scenario(lab)))
    args = ["--scenario", str(path), "--tau", "0.3", "--duration", "6", *extra]
    sim = cli(["simulate", *args, "--json"])
    assert sim.returncode == 0, sim.stderr
    ref = json.loads(sim.stdout)
    key = tmp_path / "link.key"
    assert cli(["keygen", "--out", str(key)]).returncode == 0
    p = cli(["stream", "--port", f"hostboard://lab?key={key}", "--key", str(key),
             "--source", "sim", *args, "--json", "--no-status"])
    assert p.returncode == 0, p.stderr
    ours = json.loads(p.stdout)
    assert ours["horizon_s"] == ref["horizon_s"] == 6.0 and not ours["diverged"]
    for metric in ("rmse", "peak", "rmse_steady"):
        for axis in ("x", "y", "psi"):
            assert ours[metric][axis] == pytest.approx(ref[metric][axis], rel=1e-3, abs=1e-7), (
                metric, axis)
    # The blended start is what keeps the whole-run error at millimetres (the curve starts
    # 5 cm and π/2 rad from the robot).
    assert ours["rmse"]["x"] < 0.01


@needs_emulator
@pytest.mark.parametrize("extra", [
    (), ("--error-prediction", "in-flight", "--predictor-oscillator", "0.3",
         "--command-filter", "5"),
])
def test_the_emulated_firmware_runs_lab_disturbed_as_simulate_does(cli, tmp_path, extra):
    """The same on the firmware image in QEMU (a short lockstep run): the automatic
    predictor's settings, the oscillator model, the command filter and the blended start
    reach the chip through ``SetConfig``."""
    lab = load_scenario("lab-disturbed")
    del lab["plant"]["delay"]
    path = tmp_path / "lab-steady-link.toml"
    path.write_text(_native.scenario_to_toml(validate_scenario(lab)))
    args = ["--scenario", str(path), "--tau", "0.3", "--duration", "2", *extra]
    ref = json.loads(cli(["simulate", *args, "--json"]).stdout)
    p = cli(["stream", "--port", "emulator", "--link-model", "ideal", "--source", "sim", *args,
             "--json", "--no-status"])
    assert p.returncode == 0, p.stderr
    ours = json.loads(p.stdout)
    assert ours["horizon_s"] == ref["horizon_s"] == 2.0
    for axis in ("x", "y", "psi"):
        assert ours["rmse"][axis] == pytest.approx(ref["rmse"][axis], rel=1e-3), axis
    assert ours["rmse"]["x"] < 0.01


def test_the_command_filter_smooths_the_command_at_the_same_accuracy(cli):
    """``--command-filter`` (controller.command_filter): at τ = 0.5 s with the in-flight law
    and a fast gain, the noisy poses make the command rough; a 30 rad/s low-pass on its
    feedback part cuts the command's rate of change by more than half, the tracking error
    stays within 10 %. A cut-off the controller cannot take is refused naming the field."""
    args = ["simulate", "--scenario", "lab-disturbed", "--tau", "0.5", "--error-prediction",
            "in-flight", "--predictor-oscillator", "0.3", "--k", "9", "--duration", "40",
            "--json"]
    runs = {}
    for cutoff in ("0", "30"):
        r = cli([*args, "--command-filter", cutoff])
        assert r.returncode == 0, r.stderr
        runs[cutoff] = json.loads(r.stdout)
    for axis in ("x", "y"):
        assert runs["30"]["effort_steady"][axis] < 0.5 * runs["0"]["effort_steady"][axis], axis
        assert runs["30"]["rmse_steady"][axis] < 1.1 * runs["0"]["rmse_steady"][axis], axis
    for bad in (["--command-filter", "-1"], ["--command-filter", "nan"],
                ["--controller", "no-prediction", "--command-filter", "30"]):
        r = cli([*args, *bad])
        assert r.returncode == 2 and "controller.command_filter" in r.stderr, (bad, r.stderr)


def test_tune_on_dask_writes_a_runnable_scenario(cli, tmp_path):
    args = ["tune", "--scenario", "lab-disturbed", "--tau", "0.5", "--budget", "3",
            "--duration", "8", "--train-seeds", "1", "--holdout-seeds", "7,8",
            "--out", str(tmp_path), "--json"]
    r = cli(args)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"params", "train", "holdout", "floor", "seconds"} <= set(out)
    for part in ("train", "holdout"):
        assert set(out[part]["rmse_steady"]) == {"x", "y", "psi"}
    assert out["evaluations"] == 3 and out["holdout_seeds"] == [7, 8]
    # The check of the best designs on more seeds, at every delay of the objective.
    check = out["check"]
    assert check["seeds"] == list(range(51, 59)) and check["peak_limit"] == 0.8
    assert len(check["finalists"]) == 3 and all(v["runs"] == 8 * 3 for v in check["finalists"])
    assert check["finalists"][check["chosen"]]["passed"]
    # 8 s hold fewer than three periods of anything the search could identify: it starts from
    # the scenario's guess and says so.
    assert out["disturbance_frequency"] == {"guess": 0.3, "identified": None,
                                            "searched_from": 0.3}
    assert "not identified in a run" in (tmp_path / "tuned.toml").read_text()
    assert set(out["holdout_mismatch"]) == {"-0.3", "+0.3"}
    tuned = tmp_path / "tuned.toml"
    run = cli(["simulate", "--scenario", str(tuned), "--json"])
    assert run.returncode == 0, run.stderr
    again = json.loads(run.stdout)
    assert again["tau"] == 0.5 and again["predictor"]["mode"] == "fixed"
    # The tuned file's seed is the scenario's; held-out seeds 7 and 8 through the file
    # reproduce the report exactly (results do not depend on where a run ran): the RMS over
    # the two runs, and its standard error, for two runs |a² − b²| / (4 √((a² + b²) / 2)).
    runs = [json.loads(cli(["simulate", "--scenario", str(tuned), "--seed", str(seed),
                            "--json"]).stdout)["rmse_steady"] for seed in (7, 8)]
    for axis in ("x", "y", "psi"):
        a, b = runs[0][axis], runs[1][axis]
        rms = math.sqrt((a * a + b * b) / 2)
        assert out["holdout"]["rmse_steady"][axis] == pytest.approx(rms, rel=1e-12)
        assert out["holdout"]["rmse_steady_se"][axis] == pytest.approx(
            abs(a * a - b * b) / (4 * rms), rel=1e-9)
    assert a != b  # two seeds, two different runs: the standard error is not trivially 0
    # With the default mismatch (±0.3) the design learns the delay online, started from τ,
    # bounded to [τ (1 − m) / 1.25, τ (1 + m) · 1.25]; the held-out mismatch report is the
    # file run with the plant's delay moved.
    assert out["delay"] == "estimating"
    est = load_scenario(str(tuned))["controller"]["delay_estimation"]
    assert est["initial"] == 0.5
    assert est["min"] == pytest.approx(0.5 * 0.7 / 1.25) and est["max"] == pytest.approx(
        0.5 * 1.3 * 1.25)
    assert est["probe_amplitude"] == pytest.approx(out["params"]["probe_amplitude"], rel=1e-6)
    # The command filter is searched and written with the design (0 = none).
    assert load_scenario(str(tuned))["controller"]["command_filter"] == out["params"][
        "command_filter"] >= 0
    late = [json.loads(cli(["simulate", "--scenario", str(tuned), "--seed", str(seed),
                            "--mismatch", "0.3", "--json"]).stdout)["rmse_steady"]
            for seed in (7, 8)]
    assert out["holdout_mismatch"]["+0.3"]["rmse_steady"]["x"] == pytest.approx(
        math.sqrt((late[0]["x"] ** 2 + late[1]["x"] ** 2) / 2), rel=1e-12)
    help_text = cli(["tune", "--help"]).stdout
    assert "objective" in help_text and "lambda" in help_text
    bad = cli(["tune", "--train-seeds", "1", "--holdout-seeds", "1", "--out", str(tmp_path)])
    assert bad.returncode == 2 and "must not share" in bad.stderr


def test_tune_identifies_the_disturbance_frequency_in_a_run_and_searches_the_damping(
        cli, tmp_path):
    s = validate_scenario(apply_overrides(load_scenario("lab-disturbed"), tau=0.5,
                                          controller="proposed"))
    # lab-disturbed's sinusoid: 0.05 Hz (0.314 rad/s), 0.03 m/s on x and y. Found in the
    # disturbance estimate of a run of the scenario's own design.
    found = tune.identify_disturbance_frequency(s, 0.3, 1)
    assert found is not None
    assert found["frequency"] == pytest.approx(2 * math.pi * 0.05, rel=0.01)
    assert found["amplitude"] == pytest.approx([0.03, 0.03], rel=0.1)
    assert found["explained"] > 0.5 and found["prominence"] >= 2
    # Without the sinusoid there is nothing to find (the random walk's wander is no peak).
    flat = json.loads(json.dumps(s))
    flat["disturbance"]["terms"] = [t for t in flat["disturbance"]["terms"]
                                    if t["kind"] != "sinusoid"]
    assert tune.identify_disturbance_frequency(validate_scenario(flat), 0.3, 1) is None
    # Where the scenario's design diverges at its delay (no prediction, K τ = 5 > π/2), the
    # run without the delay shows the same disturbance.
    wild = validate_scenario(apply_overrides(s, controller="no-prediction", k=10.0))
    assert _native.simulate_batch([wild])[0]["diverged"]
    assert tune.identify_disturbance_frequency(wild, 0.3, 1)["frequency"] == pytest.approx(
        found["frequency"], rel=0.005)
    # A run that counts as diverged without the delay too (a threshold of 0.1 mm) identifies
    # nothing.
    hopeless = json.loads(json.dumps(s))
    hopeless["run"]["divergence_threshold"] = 1e-4
    hopeless = validate_scenario(hopeless)
    assert _native.simulate_batch([_native.scenario_with_delay(hopeless, 0.0)])[0]["diverged"]
    assert tune.identify_disturbance_frequency(hopeless, 0.3, 1) is None
    # The search starts from the identified frequency, and the damping it picks is written.
    r = cli(["tune", "--tau", "0.5", "--budget", "3", "--train-seeds", "1", "--holdout-seeds",
             "7", "--mismatch", "0", "--out", str(tmp_path), "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["disturbance_frequency"]["identified"] == found
    assert out["disturbance_frequency"]["searched_from"] == found["frequency"]
    tuned = load_scenario(str(tmp_path / "tuned.toml"))
    assert tuned["observer"]["damping"] == out["params"]["damping"]
    assert "identified in a run: 0.31" in (tmp_path / "tuned.toml").read_text()


def test_the_check_keeps_the_first_finalist_that_neither_diverges_nor_comes_near_it():
    def run(diverged, peak):
        return {"diverged": diverged, "peak": {"x": peak, "y": peak / 2, "psi": 9.0}}

    calm = tune.check_verdict([run(False, 0.1), run(False, 0.3)], 1.0)
    assert calm == {"runs": 2, "diverged": 0, "peak": 0.3, "passed": True}
    # One diverged run, or one peak above 0.8 × the threshold, fails the check.
    lost = tune.check_verdict([run(False, 0.1), run(True, 5.0)], 1.0)
    assert lost == {"runs": 2, "diverged": 1, "peak": 0.1, "passed": False}
    near = tune.check_verdict([run(False, 0.81)], 1.0)
    assert not near["passed"] and tune.check_verdict([run(False, 0.81)], 2.0)["passed"]
    gone = tune.check_verdict([run(True, 2.0)], 1.0)
    assert gone["peak"] is None and not gone["passed"]
    # The finalists come in the order of the objective: the first that passed is kept...
    assert tune.choose_checked([near, lost, calm, calm]) == 2
    # ... and when none passed, the one with the fewest diverged runs, then the lowest peak.
    assert tune.choose_checked([gone, lost, near]) == 2
    assert tune.choose_checked([gone, lost]) == 1
    with pytest.raises(ValueError, match="--check-seeds and --holdout-seeds"):
        tune.run(tune_args(["--check-seeds", "7", "--holdout-seeds", "7,8"]))


def tune_args(extra: list[str]) -> Any:
    import argparse

    parser = argparse.ArgumentParser()
    tune.add_arguments(parser)
    return parser.parse_args(["--out", "/nonexistent/never-written", *extra])


def test_identify_oscillation_refuses_bad_input_naming_it():
    t = np.arange(0.0, 60.0, 0.005)
    y = np.column_stack([np.sin(0.5 * t), np.cos(0.5 * t)])
    assert _native.identify_oscillation(t, y, 0.2, 2.0)["frequency"] == pytest.approx(0.5)
    for args, match in (((t, y[:-1], 0.2, 2.0), "one row per time"),
                        ((t, y, 0.0, 2.0), "lo"),
                        ((t, y, 0.5, 0.4), "hi"),
                        ((t, y, 0.2, 1000.0), "Nyquist"),
                        ((t[:1000], y[:1000], 0.2, 2.0), "fewer than 3 periods"),
                        ((t[::-1].copy(), y, 0.2, 2.0), "must increase"),
                        ((t, np.where(t > 30, np.nan, y.T).T, 0.2, 2.0), "not finite")):
        with pytest.raises(ValueError, match=match):
            _native.identify_oscillation(*args)


def test_tune_fixed_delay_writes_a_design_that_keeps_tau(cli, tmp_path):
    r = cli(["tune", "--tau", "0.3", "--budget", "2", "--duration", "6", "--train-seeds", "1",
             "--holdout-seeds", "7", "--fixed-delay", "--out", str(tmp_path), "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["delay"] == "fixed" and "probe_amplitude" not in out["params"]
    assert "delay_estimation" not in load_scenario(str(tmp_path / "tuned.toml"))["controller"]
    # Matched only: a fixed delay, whatever --fixed-delay says.
    r = cli(["tune", "--tau", "0.3", "--budget", "1", "--duration", "6", "--train-seeds", "1",
             "--holdout-seeds", "7", "--mismatch", "0", "--out", str(tmp_path), "--json"])
    out = json.loads(r.stdout)
    assert out["delay"] == "fixed" and out["holdout_mismatch"] == {}


def test_tune_for_the_board_keeps_the_estimate_within_its_delay_line(cli, tmp_path):
    # The board's line holds 256 samples (1.28 s at 200 Hz), an estimate at most 255 (1.275 s).
    assert _native.BOARD_DELAY_CAPACITY == 256
    common = ["tune", "--tau", "1.0", "--budget", "1", "--duration", "6", "--train-seeds", "1",
              "--holdout-seeds", "7", "--json"]
    r = cli([*common, "--board", "--out", str(tmp_path / "board")])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # [τ(1 − m)/1.25, τ(1 + m)·1.25] = [0.56, 1.625] s, cut at the board's 1.275 s.
    assert out["board"] is True and out["estimation_bounds"] == pytest.approx([0.56, 1.275])
    tuned = load_scenario(str(tmp_path / "board" / "tuned.toml"))
    assert tuned["controller"]["delay_estimation"]["max"] == pytest.approx(1.275)
    wire = _native.board_setup(tuned)["config"]
    assert wire["delay_samples"] == 200
    assert wire["delay_estimation"]["max"] == pytest.approx(1.275)
    # Without --board the bound is the host's, and the board's check refuses the file,
    # naming the field and the limit.
    r = cli([*common, "--out", str(tmp_path / "host")])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["board"] is False and out["estimation_bounds"] == pytest.approx([0.56, 1.625])
    host = load_scenario(str(tmp_path / "host" / "tuned.toml"))
    with pytest.raises(ValueError, match=r"controller\.delay_estimation.*1\.625.*1\.275"):
        _native.board_setup(host)
    # A delay the board cannot hold at all.
    bad = cli(["tune", "--tau", "1.5", "--board", "--out", str(tmp_path / "bad")])
    assert bad.returncode == 2
    assert "controller.delay" in bad.stderr
    assert "a delay of 300 samples (1.500 s) is longer than the board's delay line holds " \
        "(256 samples, 1.280 s)" in bad.stderr
    # The board's whole line: the delay fits, fixed, but an estimate started at it has no room.
    edge = cli(["tune", "--tau", "1.28", "--board", "--out", str(tmp_path / "edge")])
    assert edge.returncode == 2
    assert "at most 1.275 s" in edge.stderr and "tau = 1.28 s" in edge.stderr
    assert "--fixed-delay" in edge.stderr and "Traceback" not in edge.stderr
    assert not (tmp_path / "edge" / "tuned.toml").exists()
    common_edge = [c if c != "1.0" else "1.28" for c in common]
    r = cli([*common_edge, "--board", "--fixed-delay", "--out", str(tmp_path / "edge")])
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["estimation_bounds"] is None
    fixed = load_scenario(str(tmp_path / "edge" / "tuned.toml"))
    assert "delay_estimation" not in fixed["controller"]
    assert _native.board_setup(fixed)["config"]["delay_samples"] == 256


#: A design near the floor at τ = 1 s on lab-disturbed (found by `omniadrc tune --tau 1`:
#: p = 5, in-flight error prediction, oscillator model). An input of the test, not a result.
NEAR_FLOOR_TAU1 = {
    "order": 5, "natural_frequency": 0.3469, "extra_pole": 15.53, "tracking_gain": 3.273,
    "terms": 1, "filter": 0.0, "outer_filter": 0.0, "error_prediction": "in-flight",
    "oscillator": 0.3242, "probe_amplitude": 0.0,
}


def test_a_design_near_the_floor_tolerates_a_30_percent_mismatch_only_by_learning_the_delay():
    from omniadrc.commands.tune import apply_params, estimation_bounds

    base = validate_scenario(apply_overrides(load_scenario("lab-disturbed"), tau=1.0))
    fixed = apply_params(base, NEAR_FLOOR_TAU1)
    learning = apply_params(base, NEAR_FLOOR_TAU1, estimation_bounds(1.0, 0.3))
    runs = [fixed, with_mismatch(fixed, 0.3), with_mismatch(fixed, -0.3),
            learning, with_mismatch(learning, 0.3), with_mismatch(learning, -0.3)]
    m = _native.simulate_batch([validate_scenario(s) for s in runs], True)

    def steady(metrics):
        st = metrics["rmse_steady"]
        return math.inf if metrics["diverged"] else max(st["x"], st["y"])

    matched = steady(m[0])
    # Matched, the design is within 2.2 x the floor sigma sqrt(tau^3/3) = 1.73 mm (one seed).
    assert matched < 2.2 * 0.003 * math.sqrt(1 / 3)
    # With the delay fixed, +-30 % ruins it (the observer-predictor loop around the
    # difference); learning it, the matched accuracy stays and +-30 % costs what the longer
    # delay costs (the floor grows as (1.3)^1.5 = 1.48).
    assert steady(m[1]) > 10 * matched and steady(m[2]) > 10 * matched
    assert steady(m[3]) < 1.05 * matched
    assert steady(m[4]) < 2.0 * matched and steady(m[5]) < matched
    assert abs(m[4]["delay_estimate"]["final_s"] - 1.3) < 0.01
    assert abs(m[5]["delay_estimate"]["final_s"] - 0.7) < 0.01


def test_sweep_follows_a_file_that_learns_the_delay(cli, tmp_path):
    from omniadrc.commands.tune import apply_params, estimation_bounds

    base = validate_scenario(apply_overrides(load_scenario("lab-disturbed"), tau=0.5,
                                             duration=4.0))
    design = apply_params(base, NEAR_FLOOR_TAU1, estimation_bounds(0.5, 0.3))
    path = tmp_path / "learning.toml"
    path.write_text(_native.scenario_to_toml(design))
    r = cli(["sweep", "--scenario", str(path), "--tau", "0.5", "--mismatch=0,0.3",
             "--controllers", "proposed,no-prediction", "--no-search", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {(row["controller"], row["delay"]) for row in rows} == {
        ("proposed", "estimating"), ("no-prediction", "fixed")}
    r = cli(["sweep", "--scenario", str(path), "--tau", "0.5", "--delay", "fixed",
             "--controllers", "proposed", "--no-search", "--out", str(tmp_path)])
    with open(tmp_path / "sweep.csv") as fh:
        assert [row["delay"] for row in csv.DictReader(fh)] == ["fixed"]
    # The file's bounds [0.28, 0.8125] s belong to its τ₀ = 0.5 s: at another τ of the grid they
    # scale with it (at τ = 0.1: [0.056, 0.1625] s), and at τ = 0 there is nothing to learn.
    moved = _native.scenario_with_delay(design, 0.1)["controller"]
    assert moved["delay"] == pytest.approx(0.1)
    assert moved["delay_estimation"]["min"] == pytest.approx(0.056)
    assert moved["delay_estimation"]["max"] == pytest.approx(0.1625)
    assert _native.scenario_with_delay(design, 0.0)["controller"].get("delay_estimation") is None
    r = cli(["sweep", "--scenario", str(path), "--tau", "0,0.1,1", "--controllers", "proposed",
             "--max-delay", "1.5", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    assert "they scale by tau/0.5" in r.stdout
    with open(tmp_path / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(float(row["tau"]), row["delay"]) for row in rows] == [
        (0.0, "fixed"), (0.1, "estimating"), (1.0, "estimating")]
    assert all(row["diverged"] == "False" for row in rows)
    # The delay search moves the learnt delay the same way: the design tracks far beyond the
    # file's own upper bound (0.8125 s) instead of failing at the first delay tried.
    with open(tmp_path / "largest_tracked_delay.csv") as fh:
        (found,) = list(csv.DictReader(fh))
    assert float(found["largest_tracked_delay_s"]) > 1.0
    # Both ways at τ = 0 are the same fixed run, listed once.
    r = cli(["sweep", "--scenario", str(path), "--tau", "0,0.5", "--delay", "fixed,estimating",
             "--controllers", "proposed", "--no-search", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "sweep.csv") as fh:
        assert [(float(row["tau"]), row["delay"]) for row in csv.DictReader(fh)] == [
            (0.0, "fixed"), (0.5, "fixed"), (0.5, "estimating")]
    # With --tau-guess the grid's τ stays in the `tau` column (the plant's delay), the guess
    # the controller starts from in `tau_guess`.
    r = cli(["sweep", "--scenario", "lab-disturbed", "--tau", "0.4,0.5", "--tau-guess", "0.45",
             "--delay", "estimating", "--controllers", "proposed", "--duration", "2",
             "--no-search", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "sweep.csv") as fh:
        assert [(float(row["tau"]), float(row["tau_guess"])) for row in csv.DictReader(fh)] == [
            (0.4, 0.45), (0.5, 0.45)]
    # A guess outside the bounds at its τ is refused, naming them.
    bad = cli(["sweep", "--scenario", str(path), "--tau", "0.1", "--tau-guess", "0.5",
               "--controllers", "proposed", "--no-search", "--out", str(tmp_path)])
    assert bad.returncode == 2 and "delay_estimation" in bad.stderr


#: The design `omniadrc tune --tau 0.5 --effort-weight 0 --mismatch 0` found (docs/method.md
#: §7, "What the tracking gain K adds to it"). An input of the test, not a result.
TRACKING_ALONE_TAU05 = {
    "order": 5, "natural_frequency": 0.24, "extra_pole": 21.0, "tracking_gain": 9.4,
    "terms": 1, "filter": 0.0, "outer_filter": 0.0, "error_prediction": "in-flight",
    "oscillator": 0.32, "probe_amplitude": 0.0,
}


def test_a_finite_tracking_gain_adds_sigma2_tau2_over_2k_to_the_floor_with_noise():
    """The in-flight law works off each new increment of the predicted error at the rate K,
    which adds about σ² τ² / (2K) to the variance of the floor with noise (docs/method.md §7).
    Checked at τ = 0.5 s where the term is large (K = 3: 0.80 → 1.00 mm) and where it is
    small (K = 9.4: 0.87 mm): the measured steady error is the formula plus the few per cent
    the constant, the sinusoid, dropouts and jitter add, and clearly above the floor with noise
    alone at K = 3."""
    from omniadrc.commands.tune import apply_params

    base = validate_scenario(apply_overrides(load_scenario("lab-disturbed"), tau=0.5))
    sigma, tau = 0.003, 0.5
    for k in (3.0, 9.4):
        runs = []
        for seed in (101, 102, 103, 104):
            s = apply_params(base, {**TRACKING_ALONE_TAU05, "tracking_gain": k})
            s["run"]["seed"] = seed
            runs.append(s)
        metrics = _native.simulate_batch(runs, True)
        assert not any(m["diverged"] for m in metrics)
        measured = math.sqrt(sum(
            m["rmse_steady"][a] ** 2 for m in metrics for a in ("x", "y")) / (2 * len(metrics)))
        with_noise = metrics[0]["floor_with_noise"]["x"]
        formula = math.sqrt(with_noise ** 2 + sigma ** 2 * tau ** 2 / (2 * k))
        assert 0.97 * formula < measured < 1.12 * formula, (k, measured, formula)
        if k == 3.0:
            assert measured > 1.2 * with_noise
