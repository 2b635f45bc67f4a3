"""The ``omniadrc`` command line: gains, simulate, scenario validation, reproduce, sweep."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import omniadrc
from omniadrc.scenario import apply_overrides, load_scenario, scenario_names


def test_gains_paper_cases_json(cli):
    r = cli(["gains", "--order", "3", "--zeta", "1.5", "--wn", "5", "--pd", "130", "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"continuous", "poles"}
    assert out["continuous"] == pytest.approx([275, 20825, 260000, 422500])
    assert all(len(p) == 2 for p in out["poles"]) and len(out["poles"]) == 4
    r = cli(["gains", "--order", "5", "--zeta", "1", "--wn", "2", "--pd", "20", "--ts", "0.005",
             "--json"])
    out = json.loads(r.stdout)
    assert set(out) == {"continuous", "poles", "discrete"}
    assert out["continuous"] == pytest.approx([84, 2724, 41920, 297600, 768000, 640000])
    assert len(out["discrete"]) == 6


def test_gains_euler_discrete_is_ts_times_continuous(cli):
    r = cli(["gains", "--order", "3", "--zeta", "1.5", "--wn", "5", "--pd", "130", "--ts",
             "0.01", "--discretization", "euler", "--json"])
    out = json.loads(r.stdout)
    assert out["discrete"] == pytest.approx([0.01 * g for g in out["continuous"]])


def test_gains_text_output(cli):
    r = cli(["gains", "--order", "3", "--zeta", "1.5", "--wn", "5", "--pd", "130", "--ts", "0.005"])
    assert r.returncode == 0
    for value in ("275", "20825", "260000", "422500", "l_xi", "discrete"):
        assert value in r.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["--order", "0", "--zeta", "1", "--wn", "2", "--pd", "20"],
        ["--order", "7", "--zeta", "1", "--wn", "2", "--pd", "20"],
        ["--order", "3", "--zeta", "1", "--wn", "0", "--pd", "20"],
        ["--order", "3", "--zeta", "1", "--wn", "-2", "--pd", "20"],
        ["--order", "3", "--zeta", "-1", "--wn", "2", "--pd", "20"],
        ["--order", "3", "--zeta", "1", "--wn", "2", "--pd", "20", "--ts", "0"],
        ["--order", "x", "--zeta", "1", "--wn", "2", "--pd", "20"],
        ["--zeta", "1", "--wn", "2", "--pd", "20"],
        ["--order", "3", "--zeta", "1", "--wn", "nan", "--pd", "20"],
    ],
)
def test_gains_bad_arguments_are_one_line_errors(cli, args):
    r = cli(["gains", *args])
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("omniadrc gains: error:")
    assert "Traceback" not in r.stderr


def _log_rows(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def _columns(header, data, name):
    return data[:, [header.index(f"{name}_{a}") for a in ("x", "y", "psi")]]


def test_simulate_json_metrics_are_those_of_its_own_time_series(cli, tmp_path):
    """The JSON metrics recomputed with numpy from the logged pose and reference (error with
    ψ wrapped; RMSE, IAE = Σ|e|·T_s, peak; steady = second half of the steps)."""
    log = tmp_path / "run.csv"
    r = cli(["simulate", "--scenario", "paper-experiment", "--duration", "5", "--json",
             "--log", str(log)])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["diverged"] is False and out["divergence_time"] is None
    assert out["horizon_s"] == pytest.approx(5.0) and out["steps"] == 1000
    assert out["steady_start_s"] == pytest.approx(2.5)
    assert out["controller"] == "proposed" and out["tau"] == pytest.approx(0.1)
    header, data = _log_rows(log)
    assert len(data) == 1000 and data[1, 0] == pytest.approx(0.005)
    err = _columns(header, data, "pose") - _columns(header, data, "reference")
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    steady = err[500:]
    expected = {
        "rmse": np.sqrt(np.mean(err**2, axis=0)), "iae": np.abs(err).sum(axis=0) * 0.005,
        "peak": np.abs(err).max(axis=0), "rmse_steady": np.sqrt(np.mean(steady**2, axis=0)),
        "iae_steady": np.abs(steady).sum(axis=0) * 0.005, "peak_steady": np.abs(steady).max(axis=0),
    }
    for key, values in expected.items():
        got = [out[key][a] for a in ("x", "y", "psi")]
        assert got == pytest.approx(values, rel=1e-5, abs=1e-9), key
    # the start is off the curve: the whole-run error is larger than the steady one
    assert out["rmse"]["x"] > 1.5 * out["rmse_steady"]["x"] > 0


def _strict_json(text):
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_simulate_json_is_strict_when_the_run_diverged_before_the_steady_window(cli):
    # B0 at K = 4 1/s, tau = 1 s: K tau > pi/2, it diverges within the first half.
    r = cli(["simulate", "--scenario", "paper-simulation", "--controller", "no-prediction",
             "--tau", "1", "--k", "4", "--json"])
    assert r.returncode == 0, r.stderr
    assert "NaN" not in r.stdout
    out = _strict_json(r.stdout)
    assert out["diverged"] is True
    assert 0 < out["divergence_time"] < out["steady_start_s"]
    for key in ("rmse_steady", "iae_steady", "peak_steady"):
        assert out[key] == {"x": None, "y": None, "psi": None}, key
    assert all(isinstance(v, float) for v in out["rmse"].values())
    text = cli(["simulate", "--scenario", "paper-simulation", "--controller", "no-prediction",
                "--tau", "1", "--k", "4"]).stdout
    assert "diverged before the window" in text and "DIVERGED at t =" in text
    # A run that tracks: numbers everywhere, divergence_time null.
    ok = _strict_json(cli(["simulate", "--duration", "2", "--json"]).stdout)
    assert ok["divergence_time"] is None
    assert all(isinstance(v, float) for v in ok["iae_steady"].values())


def test_simulate_refuses_a_run_too_long_to_hold_naming_run_duration(cli):
    r = cli(["simulate", "--duration", "1e9", "--json"])
    assert r.returncode == 2 and r.stdout == ""
    assert "run.duration" in r.stderr and "20000000 steps" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    with pytest.raises(ValueError, match="run.duration"):
        omniadrc.simulate_batch(
            [apply_overrides(load_scenario("paper-experiment"), duration=2e5)], True
        )


def test_simulate_overrides_reach_the_simulation(cli, tmp_path):
    """Every override against a scenario edited by hand (not by ``apply_overrides``), and the
    logged series against what each override must do: the measured pose scattered by the
    noise's standard deviation, the plant fed the command τ/T_s samples late."""
    log = tmp_path / "run.csv"
    plot = tmp_path / "run.png"
    noise = 0.005
    r = cli(["simulate", "--scenario", "paper-experiment", "--controller", "no-prediction",
             "--tau", "0.2", "--order", "3", "--k", "1.2", "--disturbance", "constant",
             "--noise", str(noise), "--duration", "4", "--seed", "3", "--discretization",
             "euler", "--log", str(log), "--plot", str(plot), "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["controller"] == "no-prediction" and out["tau"] == pytest.approx(0.2)
    assert out["horizon_s"] == pytest.approx(4.0)
    header, data = _log_rows(log)
    assert header[:4] == ["t", "pose_x", "pose_y", "pose_psi"]
    assert len(data) == 800
    assert plot.stat().st_size > 10_000
    # --noise: measured − true position is N(0, noise²) (800 samples: ±15 % on the std)
    scatter = (_columns(header, data, "measured") - _columns(header, data, "pose"))[:, :2]
    assert np.std(scatter, axis=0) == pytest.approx([noise, noise], rel=0.15)
    assert np.abs(np.mean(scatter, axis=0)).max() < 4 * noise / math.sqrt(800)
    # --tau: the plant's delay follows the controller's, 40 samples
    cmd = data[:, [header.index(f"command_{a}") for a in ("vx", "vy", "w")]]
    applied = data[:, [header.index(f"applied_{a}") for a in ("vx", "vy", "w")]]
    assert np.array_equal(applied[40:], cmd[:-40]) and not applied[:40].any()
    # --disturbance constant: the simulator's preset, constant over the run
    dist = _columns(header, data, "disturbance")
    preset = omniadrc.validate_scenario({"disturbance": omniadrc.disturbance_preset("constant")})
    assert dist[0].any() and np.all(dist == dist[0])
    # The same scenario edited by hand gives the same run.
    hand = load_scenario("paper-experiment")
    hand["controller"].update(kind="no-prediction", delay=0.2, tracking_gain=1.2)
    hand["observer"].update(order=3, discretization="euler")
    hand["disturbance"] = preset["disturbance"]
    hand["measurement"]["position_noise"] = noise
    hand["run"].update(duration=4.0, seed=3)
    m = omniadrc.simulate(hand)["metrics"]
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        for axis in ("x", "y", "psi"):
            assert out[key][axis] == pytest.approx(m[key][axis], rel=1e-12), (key, axis)
    # and each override matters: without the noise (or with another seed) the run differs
    for field, value in (("measurement.position_noise", 0.0), ("run.seed", 4),
                         ("observer.order", 5), ("controller.tracking_gain", 1.0)):
        table, name = field.split(".")
        other = {**hand, table: {**hand[table], name: value}}
        assert omniadrc.simulate(other)["metrics"]["rmse"]["x"] != pytest.approx(
            out["rmse"]["x"], rel=1e-9
        ), field


def test_simulate_noise_changes_the_tracking_error_as_seen_from_outside(cli):
    """``--noise 0.01``: measured poses 1 cm off at random make the RMSE larger (0.040 m →
    about 0.09 m); a run without noise repeats itself exactly for any seed."""
    base = ["simulate", "--scenario", "paper-experiment", "--duration", "10", "--json"]
    clean = json.loads(cli(base).stdout)
    noisy = json.loads(cli([*base, "--noise", "0.01"]).stdout)
    assert noisy["rmse"]["x"] > 1.5 * clean["rmse"]["x"]
    assert json.loads(cli([*base, "--seed", "9"]).stdout)["rmse"] == clean["rmse"]


def test_simulate_text_table(cli):
    """The table prints the JSON's numbers (6 significant digits)."""
    args = ["simulate", "--scenario", "paper-simulation", "--duration", "2"]
    r = cli(args)
    assert r.returncode == 0
    out = json.loads(cli([*args, "--json"]).stdout)
    lines = {line[:24].strip(): line[24:].split() for line in r.stdout.splitlines()}
    for label, key in (("RMSE", "rmse"), ("IAE [·s]", "iae"), ("peak |e|", "peak"),
                       ("RMSE (steady)", "rmse_steady")):
        assert [float(v) for v in lines[label]] == pytest.approx(
            [out[key][a] for a in ("x", "y", "psi")], rel=1e-5), label
    assert "horizon 2 s (400 steps), steady window from 1 s" in r.stdout
    assert "diverged: no" in r.stdout


SCENARIO_FOLDER = Path(__file__).parents[1] / "scenarios"


def test_shipped_scenarios_are_the_scenario_folder_and_parse_the_same_in_python_and_rust():
    files = sorted(SCENARIO_FOLDER.glob("*.toml"), key=lambda f: f.stem)
    assert len(files) >= 3
    assert scenario_names() == [f.stem for f in files]
    for f in files:
        text = f.read_text(encoding="utf-8")
        assert omniadrc._native.builtin_scenario_text(f.stem) == text
        py = omniadrc.validate_scenario(load_scenario(f.stem))
        assert py == omniadrc.scenario_from_toml(text)
    with pytest.raises(ValueError, match="paper-experiment"):
        omniadrc._native.builtin_scenario_text("no-such-scenario")


@pytest.mark.parametrize(
    "toml_text,field",
    [
        ("[observer]\norder = 0\n", "observer.order"),
        ("[observer]\nordr = 3\n", "observer.ordr"),
        ("[observer]\ndamping = 'high'\n", "observer.damping"),
        ("[controller]\nkind = 'pid'\n", "controller.kind"),
        ("[controller]\ndelay = 0.1234\n", "controller.delay"),
        ("[plant]\ninitial_pose = [1.0, 2.0]\n", "plant.initial_pose"),
        ("colour = 'red'\n", "colour"),
        ("[run]\nduration = -1.0\n", "run.duration"),
        ("[[disturbance.terms]]\nkind = 'constant'\nvalue = [1, 2]\n", "disturbance.terms"),
    ],
)
def test_scenario_validation_errors_name_the_field(cli, tmp_path, toml_text, field):
    path = tmp_path / "bad.toml"
    path.write_text(toml_text)
    with pytest.raises(ValueError, match=field.replace(".", r"\.").replace("[", r"\[")):
        omniadrc.validate_scenario(load_scenario(str(path)))
    r = cli(["simulate", "--scenario", str(path), "--json"])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], r.stderr
    assert r.stdout == ""


def test_scenario_loading_errors(cli, tmp_path):
    r = cli(["simulate", "--scenario", "no-such-scenario"])
    assert r.returncode == 2 and "no-such-scenario" in r.stderr
    bad = tmp_path / "broken.toml"
    bad.write_text("[observer\n")
    r = cli(["simulate", "--scenario", str(bad)])
    assert r.returncode == 2 and "invalid TOML" in r.stderr
    r = cli(["simulate", "--scenario", str(tmp_path / "missing.toml")])
    assert r.returncode == 2 and "does not exist" in r.stderr
    r = cli(["simulate", "--tau", "100"])
    assert r.returncode == 2 and "controller.delay" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_empty_scenario_file_runs_with_defaults(cli, tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    r = cli(["simulate", "--scenario", str(path), "--duration", "1", "--json"])
    assert r.returncode == 0, r.stderr


REPRODUCE_FILES = [
    "figure3_paper_simulation_tau0.5.png",
    "figure4_paper_simulation_tau1.0.png",
    "experiment_tau0.1_p5.png",
    "experiment_tau0.2_p5.png",
    "experiment_tau0.3_p5.png",
    "comparison.md",
    "comparison.csv",
    "table1_p3.md",
    "table1_p3.csv",
    "table2_p4.md",
    "table2_p4.csv",
    "table3_p5.md",
    "table3_p5.csv",
    "results.json",
    "report.md",
    "README.md",
]


def test_reproduce_quick_writes_every_promised_file(cli, tmp_path):
    out = tmp_path / "rep"
    r = cli(["reproduce", "--quick", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    for name in REPRODUCE_FILES:
        path = out / name
        assert path.is_file(), name
        assert path.stat().st_size > (20_000 if name.endswith(".png") else 50), name
    # The tables hold the paper's numbers next to both simulations, for each delay.
    with open(out / "table3_p5.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9
    paper = [r for r in rows if r["source"].startswith("paper")]
    assert [float(r["rmse_x"]) for r in paper] == [0.0134, 0.0045, 0.0292]
    sims = [r for r in rows if not r["source"].startswith("paper")]
    assert all(float(r["rmse_x"]) > 0 and float(r["horizon_s"]) > 0 for r in sims)
    assert "Table 3" in (out / "table3_p5.md").read_text()
    results = _strict_json((out / "results.json").read_text())
    assert results["quick"] is True

    # Figures 3-4: B2 keeps its tau = 0.5 s design (m = 1, K_i = 3 1/s). The figure runs keep
    # their full length in quick mode, so the Fig. 4 divergence is in the outputs.
    with open(out / "comparison.csv") as fh:
        comparison = {(r["figure"], r["run"]): r for r in csv.DictReader(fh)}
    assert set(comparison) == {("3", "proposed"), ("3", "b2-fixed"), ("4", "proposed"),
                               ("4", "b2-fixed"), ("4", "b2-auto")}
    fixed3, fixed4, auto4 = (comparison[k] for k in (("3", "b2-fixed"), ("4", "b2-fixed"),
                                                      ("4", "b2-auto")))
    assert fixed3["stages"] == fixed4["stages"] == "1"
    assert float(fixed3["stage_gain"]) == float(fixed4["stage_gain"]) == 3.0
    assert int(auto4["stages"]) > 1
    assert fixed3["diverged"] == "False" and comparison[("4", "proposed")]["diverged"] == "False"
    assert fixed4["diverged"] == "True" and auto4["diverged"] == "False"
    t_div = float(fixed4["divergence_time_s"])
    assert 5.0 < t_div < 40.0 and float(fixed4["horizon_s"]) == pytest.approx(t_div, abs=0.01)
    fig4 = results["figures"]["figure4"]["runs"]
    assert fig4["b2-fixed"]["metrics"]["diverged"] is True
    assert fig4["b2-fixed"]["metrics"]["divergence_time"] == pytest.approx(t_div)
    assert fig4["b2-fixed"]["metrics"]["rmse_steady"]["x"] is None  # NaN → null
    assert fig4["b2-auto"]["stages"] == int(auto4["stages"])
    # The report tells it from the numbers: both B2 designs and the divergence time.
    report = (out / "report.md").read_text()
    assert f"diverges: its position error passes the divergence threshold at t = {t_div:.1f} s" \
        in report
    assert "This run agrees for the design held fixed." in report
    assert f"m = {auto4['stages']} stages" in report
    assert report.count("### Table") == 3 and "paper (real robot)" in report
    assert "Quick mode" in report and "horizon" in report


def test_sweep_writes_csv_plot_and_delay_table(cli, tmp_path):
    out = tmp_path / "sweep"
    r = cli(["sweep", "--scenario", "paper-experiment", "--controllers", "proposed,no-prediction",
             "--tau", "0:0.2:0.1", "--order", "3,5", "--duration", "6", "--max-delay", "0.4",
             "--tolerance", "0.05", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 3 * 2
    assert {r["controller"] for r in rows} == {"proposed", "no-prediction"}
    assert {float(r["tau"]) for r in rows} == {0.0, 0.1, 0.2}
    assert (out / "sweep.png").stat().st_size > 10_000
    with open(out / "largest_tracked_delay.csv") as fh:
        table = list(csv.DictReader(fh))
    # One delay search per observer order and controller.
    assert [(t["controller"], t["p"]) for t in table] == [
        ("proposed", "3"), ("no-prediction", "3"), ("proposed", "5"), ("no-prediction", "5")
    ]
    assert "largest_tracked_delay_s" in r.stdout


def test_sweep_bad_list_is_one_line_error(cli):
    r = cli(["sweep", "--tau", "1:0:0.1"])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    r = cli(["sweep", "--controllers", "pid"])
    assert r.returncode == 2 and "pid" in r.stderr


def test_help_lists_the_commands(cli):
    r = cli(["--help"])
    assert r.returncode == 0
    for name in ("gains", "simulate", "reproduce", "sweep", "demo"):
        assert name in r.stdout
    r = cli([])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_overrides_leave_the_given_scenario_untouched():
    base = load_scenario("paper-experiment")
    before = json.dumps(base, sort_keys=True)
    out = apply_overrides(base, controller="no-prediction", order=3, k=[1.0, 2.0, 3.0],
                          discretization="euler", noise=0.01, duration=2.0, seed=5)
    assert json.dumps(base, sort_keys=True) == before
    assert out["observer"] == {**base["observer"], "order": 3, "discretization": "euler"}
    assert out["measurement"]["position_noise"] == 0.01 and out["run"]["seed"] == 5
    assert out["controller"]["tracking_gain"] == [1.0, 2.0, 3.0]


def test_an_override_into_a_field_that_is_not_a_table_names_it(cli, tmp_path):
    path = tmp_path / "flat.toml"
    path.write_text("observer = 3\n")
    r = cli(["simulate", "--scenario", str(path), "--order", "4"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == (
        "omniadrc simulate: error: scenario field observer: must be a table, got int"
    )
    # without an override the simulator's validation names it too
    r = cli(["simulate", "--scenario", str(path)])
    assert r.returncode == 2 and "observer" in r.stderr
