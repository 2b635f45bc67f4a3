"""Regenerate the paper's evidence from simulation: Figures 3-4, experiment figures, Tables 1-3.

* Figures 3 and 4: plane trajectories on ``paper-simulation`` at τ = 0.5 s and 1 s, the proposed
  scheme against the sequential sub-predictors (B2, the paper's comparison [4]). B2 keeps the
  design it has at τ = 0.5 s (:data:`FIXED_SUB_PREDICTORS`: one stage, stage gain 3 1/s) at
  both delays, as the paper compares one design at two delays; Figure 4 also shows B2 re-tuned
  for 1 s (the simulator's automatic design, stages of at most 0.1 s), what a user of B2 would
  do. Metrics of every run in ``comparison.md``/``.csv``.
* Experiment figures (trajectory, body velocities, position and orientation errors) for
  τ = 0.1, 0.2, 0.3 s with p = 5 on ``paper-experiment-disturbed`` (the experiment with VICON
  noise, link jitter, motor limits and a persistent disturbance: the realistic counterpart of
  the paper's robot runs).
* Tables 1-3 (p = 3, 4, 5; τ = 0.1, 0.2, 0.3 s): RMSE and IAE per axis from the ideal
  (``paper-experiment``) and the realistic (``paper-experiment-disturbed``) simulation, next to
  the paper's experimental numbers, as Markdown and CSV.
* ``report.md``: the tables, and a paragraph per figure written from this run's numbers;
  ``results.json``: every metric; ``README.md``: the list of files.

All runs go through the simulator's parallel batch API. ``--quick`` shortens the experiment and
table runs (for CI; their numbers then are not comparable with the paper's); the figure runs
keep their full length, so Figure 4 shows what it shows in both modes.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from omniadrc import _native
from omniadrc.commands.simulate import json_safe
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

NAME = "reproduce"
HELP = "regenerate the paper's figures and tables from simulation"

#: The paper's experimental Tables 1-3 (real robot; docs/method.md §7): (p, τ) → RMSE x, y, ψ and
#: IAE x, y, ψ (m, rad; IAE in m·s, rad·s; horizon not stated in the paper).
PAPER_TABLES: dict[tuple[int, float], tuple[float, float, float, float, float, float]] = {
    (3, 0.1): (0.0083, 0.0056, 0.0538, 0.0992, 0.1009, 0.7078),
    (3, 0.2): (0.0042, 0.0072, 0.014, 0.07673, 0.1496, 0.2928),
    (3, 0.3): (0.0234, 0.251, 0.1419, 0.4955, 0.5286, 2.9226),
    (4, 0.1): (0.0055, 0.0068, 0.1273, 0.0942, 0.1324, 1.7401),
    (4, 0.2): (0.0042, 0.0074, 0.0142, 0.0739, 0.1513, 0.3043),
    (4, 0.3): (0.0519, 0.0385, 0.2077, 0.9921, 0.7941, 3.7811),
    (5, 0.1): (0.0134, 0.0065, 0.0967, 0.132, 0.1218, 1.297),
    (5, 0.2): (0.0045, 0.0076, 0.0197, 0.0806, 0.1555, 0.4293),
    (5, 0.3): (0.0292, 0.0325, 0.2369, 0.5858, 0.6533, 4.6995),
}
TABLE_ORDERS = (3, 4, 5)
TABLE_DELAYS = (0.1, 0.2, 0.3)
EXPERIMENT_ORDER = 5
QUICK_DURATION = 8.0
METRIC_COLUMNS = ("rmse_x", "rmse_y", "rmse_psi", "iae_x", "iae_y", "iae_psi")
METRIC_HEADINGS = (
    "RMSE x [m]", "RMSE y [m]", "RMSE ψ [rad]", "IAE x [m·s]", "IAE y [m·s]", "IAE ψ [rad·s]",
)
SOURCES = {
    "ideal": ("paper-experiment", "simulation, ideal (paper-experiment)"),
    "realistic": (
        "paper-experiment-disturbed",
        "simulation, realistic (paper-experiment-disturbed)",
    ),
}
PAPER_SOURCE = "paper (real robot)"

#: B2 as designed for τ = 0.5 s and held fixed in Figures 3 and 4: one sub-predictor stage
#: (it bridges the whole delay) with stage gain K_i = 3 1/s (K_i h = 1.5 < π/2 at 0.5 s, 3 at
#: 1 s).
FIXED_SUB_PREDICTORS = {"stages": 1, "stage_gain": 3.0}
#: Figure → delay (s) and its runs. Run keys: ``proposed``; ``b2-fixed`` (B2 with
#: :data:`FIXED_SUB_PREDICTORS`, the paper's comparison); ``b2-auto`` (B2 re-tuned for the
#: delay by the simulator's automatic design).
FIGURES: dict[int, tuple[float, tuple[str, ...]]] = {
    3: (0.5, ("proposed", "b2-fixed")),
    4: (1.0, ("proposed", "b2-fixed", "b2-auto")),
}
RUN_CONTROLLER = {"proposed": "proposed", "b2-fixed": "sub-predictors", "b2-auto": "sub-predictors"}
RUN_STYLES = {
    "proposed": {"color": "tab:blue"},
    "b2-fixed": {"color": "tab:red"},
    "b2-auto": {"color": "tab:purple", "linestyle": (0, (5, 2))},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc reproduce``."""
    parser.add_argument(
        "--out", default="out/reproduce", metavar="DIR",
        help="output directory (default: out/reproduce)",
    )
    parser.add_argument(
        "--quick", action="store_true",
        help=f"shortened experiment and table runs ({QUICK_DURATION:g} s) for CI; their "
        "numbers are not comparable to the paper",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _flat_metrics(m: Mapping[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        for axis in ("x", "y", "psi"):
            row[f"{key}_{axis}"] = m[key][axis]
    row["diverged"] = m["diverged"]
    row["divergence_time"] = m["divergence_time"]
    row["horizon_s"] = m["horizon_s"]
    return row


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    def cell(v: Any) -> Any:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return v

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([[cell(v) for v in row] for row in rows])


def _run_batch(scenarios: Mapping[Any, Any], metrics_only: bool) -> dict[Any, Any]:
    """Runs the scenarios (values) in parallel; results by key."""
    results = _native.simulate_batch(list(scenarios.values()), metrics_only)
    return dict(zip(scenarios, results, strict=True))


class _Progress:
    """A tqdm bar (or nothing), advanced by units of work."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit="step", desc="reproduce", leave=True)

    def step(self, n: int, what: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(what, refresh=False)
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


# -- Figures 3-4 ---------------------------------------------------------------------------------


def figure_scenario(base: Mapping[str, Any], key: str, tau: float) -> dict[str, Any]:
    """The scenario of run ``key`` (see :data:`FIGURES`) at delay ``tau``."""
    s = apply_overrides(base, controller=RUN_CONTROLLER[key], tau=tau)
    if key == "b2-fixed":
        s["controller"].update(FIXED_SUB_PREDICTORS)
    return validate_scenario(s)


def sub_predictor_design(scenario: Mapping[str, Any]) -> tuple[int, float]:
    """The stages m and the (x-axis) stage gain K_i (1/s) the core gives the scenario's B2:
    ``controller.stages``/``stage_gain``, or its automatic choice for the delay."""
    c = scenario["controller"]
    ctrl = _native.Controller(
        "sub-predictors", ts=scenario["run"]["sample_time"], tau=c["delay"],
        order=scenario["observer"]["order"], stages=c.get("stages"),
        stage_gain=c.get("stage_gain"),
    )
    stages, gain = ctrl.stages, ctrl.stage_gain
    assert stages is not None and gain is not None
    return int(stages), float(gain[0])


def run_design(key: str, scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The controller design of a figure run, for tables and legends."""
    c = scenario["controller"]
    if key == "proposed":
        return {"design": f"p = {scenario['observer']['order']}, K = {c['tracking_gain']}",
                "stages": None, "stage_gain": None}
    m, gain = sub_predictor_design(scenario)
    if key == "b2-fixed":
        return {"design": "fixed at its τ = 0.5 s design", "stages": m, "stage_gain": gain}
    return {"design": f"re-tuned for τ = {c['delay']:g} s (automatic)", "stages": m,
            "stage_gain": gain}


def run_label(key: str, scenario: Mapping[str, Any], design: Mapping[str, Any]) -> str:
    """Legend entry of a figure run."""
    tau = scenario["controller"]["delay"]
    if key == "proposed":
        return f"proposed (ESO + Taylor predictor, {design['design']})"
    m = design["stages"]
    h = tau / m
    if key == "b2-fixed":
        return (f"B2 sub-predictors, τ = 0.5 s design held fixed: m = {m}, "
                f"K_i = {design['stage_gain']:g} 1/s (paper's comparison)")
    return (f"B2 sub-predictors re-tuned for τ = {tau:g} s: m = {m} stages of h = {h:g} s, "
            f"K_i = {design['stage_gain']:g} 1/s")


def _position(m: Mapping[str, Any], key: str) -> float:
    return math.hypot(m[key]["x"], m[key]["y"])


def _describe_run(name: str, m: Mapping[str, Any]) -> str:
    if m["diverged"]:
        return (f"{name} diverges: its position error passes the divergence threshold at "
                f"t = {m['divergence_time']:.1f} s")
    return (f"{name} tracks: overall position RMSE {_position(m, 'rmse'):.3g} m, steady "
            f"(t ≥ {m['steady_start_s']:g} s) {_position(m, 'rmse_steady'):.3g} m")


RUN_NAMES = {
    "proposed": "the proposed scheme",
    "b2-fixed": "B2 with its τ = 0.5 s design",
    "b2-auto": "B2 re-tuned for this delay",
}


def figure_paragraph(fig: int, tau: float, metrics: Mapping[str, Mapping[str, Any]],
                     labels: Mapping[str, str]) -> str:
    """What Figure ``fig`` shows, from its runs' metrics."""
    parts = [f"**Figure {fig}** (`figure{fig}_paper_simulation_tau{tau:.1f}.png`, τ = {tau:g} s)."]
    for key, m in metrics.items():
        sentence = _describe_run(RUN_NAMES[key], m)
        parts.append(sentence[0].upper() + sentence[1:] + ".")
    p, b = metrics["proposed"], metrics["b2-fixed"]
    if fig == 3:
        parts.append(
            "The paper finds that without disturbance [4] follows the curve better than the "
            "proposed scheme."
        )
        if not b["diverged"] and not p["diverged"]:
            ratio = _position(b, "rmse") / _position(p, "rmse")
            steady = _position(b, "rmse_steady") / _position(p, "rmse_steady")
            parts.append(
                f"This run {'agrees' if ratio < 1 else 'does not agree'}: B2's overall "
                f"position RMSE is {ratio:.2f} times the proposed scheme's (steady: "
                f"{steady:.2f} times); the overall value is dominated by how fast each "
                "converges from the common initial error."
            )
    if fig == 4:
        parts.append(
            "The paper finds that at 1 s the scheme of [4] no longer follows the curve while "
            "the proposed scheme does."
        )
        agrees = b["diverged"] and not p["diverged"]
        parts.append(
            "This run agrees for the design held fixed." if agrees else
            "This run does not reproduce that for the design held fixed."
        )
        auto = metrics.get("b2-auto")
        if auto is not None and b["diverged"] and not auto["diverged"]:
            parts.append(
                f"Re-tuned ({labels['b2-auto'].split(': ', 1)[-1]}), B2 tracks again in this "
                "noise- and disturbance-free simulation: the failure of Figure 4 is that of a "
                "design kept from 0.5 s, not a limit of sub-predictors as such."
            )
    return " ".join(parts)


# -- Experiment figures and Tables 1-3 ------------------------------------------------------


def experiment_paragraph(tau: float, run: Mapping[str, Any]) -> str:
    """What one experiment figure shows, from its run."""
    m = run["metrics"]
    cmd = np.asarray(run["command"])
    raw = np.asarray(run["command_unsaturated"])
    saturated = float(np.mean(np.any(np.abs(cmd - raw) > 1e-6, axis=1))) if len(cmd) else 0.0
    text = (
        f"τ = {tau:g} s (`experiment_tau{tau:.1f}_p{EXPERIMENT_ORDER}.png`): "
        + _describe_run("the proposed scheme", m)
    )
    if not m["diverged"]:
        text += (
            f", steady ψ RMSE {m['rmse_steady']['psi']:.3g} rad, steady peak |e_x| "
            f"{m['peak_steady']['x']:.3g} m, |e_y| {m['peak_steady']['y']:.3g} m"
        )
    return text + f"; the command is saturated in {100 * saturated:.1f} % of the samples."


def _ratio_range(values: Sequence[float]) -> str:
    finite = [v for v in values if math.isfinite(v) and v > 0]
    if not finite:
        return "–"
    lo, hi = min(finite), max(finite)
    return f"{lo:.2g}×" if math.isclose(lo, hi, rel_tol=0.05) else f"{lo:.2g}× to {hi:.2g}×"


def tables_paragraph(table_metrics: Mapping[tuple[str, int, float], Mapping[str, Any]]) -> str:
    """How the simulated Tables 1-3 compare with the paper's, from the numbers."""
    lines = []
    for source, (_, label) in SOURCES.items():
        ratios = {axis: [] for axis in ("x", "y", "psi")}
        diverged = []
        for (src, p, tau), m in table_metrics.items():
            if src != source:
                continue
            if m["diverged"]:
                diverged.append(f"p = {p}, τ = {tau:g} s")
                continue
            paper = PAPER_TABLES[(p, tau)]
            for i, axis in enumerate(("x", "y", "psi")):
                ratios[axis].append(m["rmse"][axis] / paper[i])
        text = (
            f"- {label}: RMSE / paper's RMSE is {_ratio_range(ratios['x'])} on x, "
            f"{_ratio_range(ratios['y'])} on y, {_ratio_range(ratios['psi'])} on ψ"
        )
        if diverged:
            text += f"; diverged: {', '.join(diverged)}"
        lines.append(text + ".")
    growth = []
    for p in TABLE_ORDERS:
        paper = PAPER_TABLES[(p, 0.3)][0] / PAPER_TABLES[(p, 0.1)][0]
        sims = []
        for source in SOURCES:
            a, b = table_metrics[(source, p, 0.1)], table_metrics[(source, p, 0.3)]
            if a["diverged"] or b["diverged"]:
                sims.append(f"{source} –")
            else:
                sims.append(f"{source} {b['rmse']['x'] / a['rmse']['x']:.2g}×")
        growth.append(f"p = {p}: paper {paper:.2g}×, {', '.join(sims)}")
    lines.append(
        "- From τ = 0.1 s to 0.3 s the x RMSE grows by: " + "; ".join(growth) + "."
    )
    return "\n".join(lines)


def table_rows(p: int, table_metrics: Mapping[tuple[str, int, float], Mapping[str, Any]],
               labels: Callable[[str], str]) -> list[list[Any]]:
    """Rows of Table ``p``: per delay, the paper's numbers then each simulation."""
    rows: list[list[Any]] = []
    for tau in TABLE_DELAYS:
        rows.append([tau, PAPER_SOURCE, *PAPER_TABLES[(p, tau)], None, False])
        for source, (_, label) in SOURCES.items():
            m = _flat_metrics(table_metrics[(source, p, tau)])
            rows.append(
                [tau, labels(label), *[m[k] for k in METRIC_COLUMNS], m["horizon_s"],
                 m["diverged"]]
            )
    return rows


# -- the command ----------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    """Run every simulation of the reproduction and write the figures, tables and report."""
    from omniadrc import plots

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = QUICK_DURATION if args.quick else None
    started = time.perf_counter()

    # 1. Scenarios.
    sim_base = load_scenario("paper-simulation")
    fig_scenarios = {
        (fig, key): figure_scenario(sim_base, key, tau)
        for fig, (tau, keys) in FIGURES.items()
        for key in keys
    }
    designs = {k: run_design(k[1], s) for k, s in fig_scenarios.items()}
    realistic_base = load_scenario(SOURCES["realistic"][0])
    exp_scenarios = {
        tau: validate_scenario(
            apply_overrides(realistic_base, tau=tau, order=EXPERIMENT_ORDER, duration=duration)
        )
        for tau in TABLE_DELAYS
    }
    table_scenarios = {}
    for source, (name, _) in SOURCES.items():
        base = load_scenario(name)
        for p in TABLE_ORDERS:
            for tau in TABLE_DELAYS:
                table_scenarios[(source, p, tau)] = validate_scenario(
                    apply_overrides(base, tau=tau, order=p, duration=duration)
                )

    n_files = len(FIGURES) + len(TABLE_DELAYS) + len(TABLE_ORDERS) + 2
    progress = _Progress(
        len(fig_scenarios) + len(exp_scenarios) + len(table_scenarios) + n_files,
        enabled=not args.no_progress,
    )
    written: list[Path] = []
    report: list[str] = []
    try:
        # 2. Runs (parallel, GIL released).
        fig_runs = _run_batch(fig_scenarios, metrics_only=False)
        progress.step(len(fig_scenarios), "figures 3-4 runs")
        exp_runs = _run_batch(exp_scenarios, metrics_only=False)
        progress.step(len(exp_scenarios), "experiment runs")
        table_metrics = _run_batch(table_scenarios, metrics_only=True)
        progress.step(len(table_scenarios), "table runs")

        # 3. Figures 3-4 and their comparison table.
        comparison_rows = []
        figure_texts = []
        order = sim_base["observer"]["order"]
        for fig, (tau, keys) in FIGURES.items():
            runs = {key: fig_runs[(fig, key)] for key in keys}
            labels = {
                key: run_label(key, fig_scenarios[(fig, key)], designs[(fig, key)])
                for key in keys
            }
            fixed = runs["b2-fixed"]["metrics"]
            if fig == 3:
                what = "proposed scheme against B2 (sequential sub-predictors)"
            else:
                what = (
                    "B2 with its τ = 0.5 s design "
                    + (f"diverges at {fixed['divergence_time']:.1f} s"
                       if fixed["diverged"] else "still tracks")
                    + (", B2 re-tuned tracks" if not runs["b2-auto"]["metrics"]["diverged"]
                       else ", B2 re-tuned diverges too")
                )
            path = out / f"figure{fig}_paper_simulation_tau{tau:.1f}.png"
            plots.plot_plane_comparison(
                runs, path, labels=labels, styles=RUN_STYLES,
                title=f"Figure {fig} (simulation, paper-simulation curve, no disturbance), "
                f"τ = {tau:g} s, p = {order}: {what}",
            )
            written.append(path)
            progress.step(1, path.name)
            for key in keys:
                m = _flat_metrics(runs[key]["metrics"])
                d = designs[(fig, key)]
                comparison_rows.append(
                    [fig, tau, key, RUN_CONTROLLER[key], d["design"], d["stages"],
                     d["stage_gain"]] + [m[k] for k in (
                        "rmse_x", "rmse_y", "rmse_psi", "rmse_steady_x", "rmse_steady_y",
                        "rmse_steady_psi", "peak_x", "peak_y", "diverged", "divergence_time",
                        "horizon_s",
                    )]
                )
            figure_texts.append(
                figure_paragraph(fig, tau, {k: runs[k]["metrics"] for k in keys}, labels)
            )
        comp_header = [
            "figure", "tau_s", "run", "controller", "design", "stages", "stage_gain",
            "rmse_x", "rmse_y", "rmse_psi", "rmse_steady_x", "rmse_steady_y", "rmse_steady_psi",
            "peak_x", "peak_y", "diverged", "divergence_time_s", "horizon_s",
        ]
        _write_csv(out / "comparison.csv", comp_header, comparison_rows)
        comparison_md = (
            "Scenario `paper-simulation` (no disturbance, no noise), metres and radians; steady "
            "= second half of the planned run; a diverged run stops when its position error "
            f"passes {fig_scenarios[(3, 'proposed')]['run']['divergence_threshold']:g} m, and its "
            "metrics cover the time until then (`horizon_s`).\n\n"
            + _markdown_table(
                ["figure", "τ [s]", "run", "design", "stages m", "stage gain [1/s]",
                 "RMSE x [m]", "RMSE y [m]", "RMSE ψ [rad]", "steady RMSE x [m]",
                 "steady RMSE y [m]", "steady RMSE ψ [rad]", "peak x [m]", "peak y [m]",
                 "diverged", "diverged at [s]", "horizon [s]"],
                [r[:3] + r[4:] for r in comparison_rows],
            )
        )
        (out / "comparison.md").write_text(
            "# Figures 3-4: proposed scheme against sequential sub-predictors\n\n"
            + comparison_md + "\n"
        )
        written += [out / "comparison.csv", out / "comparison.md"]

        # 4. Experiment figures.
        exp_texts = []
        for tau in TABLE_DELAYS:
            path = out / f"experiment_tau{tau:.1f}_p{EXPERIMENT_ORDER}.png"
            plots.plot_experiment(
                exp_runs[tau], path,
                title=f"Experiment (realistic simulation, paper-experiment-disturbed): "
                f"τ = {tau:g} s, p = {EXPERIMENT_ORDER}",
            )
            written.append(path)
            exp_texts.append("- " + experiment_paragraph(tau, exp_runs[tau]))
            progress.step(1, path.name)

        # 5. Tables 1-3.
        header = ["tau_s", "source", *METRIC_COLUMNS, "horizon_s", "diverged"]
        md_header = ["τ [s]", "source", *METRIC_HEADINGS, "horizon [s]", "diverged"]
        horizons = sorted({m["horizon_s"] for m in table_metrics.values()})
        planned = sorted({s["run"]["duration"] for s in table_scenarios.values()})
        tables_md = []
        short = {label: f"sim. {source}" for source, (_, label) in SOURCES.items()}
        for i, p in enumerate(TABLE_ORDERS, start=1):
            stem = f"table{i}_p{p}"
            _write_csv(out / f"{stem}.csv", header, table_rows(p, table_metrics, lambda s: s))
            rows = table_rows(p, table_metrics, lambda s: short.get(s, s))
            text = (
                f"### Table {i}: error indices with an observer of p = {p} states\n\n"
                + _markdown_table(md_header, rows) + "\n"
            )
            (out / f"{stem}.md").write_text(
                text.replace("### ", "# ", 1)
                + "\nRMSE in m (x, y) and rad (ψ); IAE in m·s and rad·s over the simulated "
                "horizon (column `horizon`); the paper does not state its horizon, so IAE "
                "compares only roughly.\n"
            )
            tables_md.append(text)
            written += [out / f"{stem}.csv", out / f"{stem}.md"]
            progress.step(1, stem)

        # 6. Everything as JSON.
        summary = {
            "quick": bool(args.quick),
            "fixed_sub_predictor_design": FIXED_SUB_PREDICTORS,
            "figures": {
                f"figure{fig}": {
                    "tau": tau,
                    "runs": {
                        key: {
                            "controller": RUN_CONTROLLER[key],
                            **designs[(fig, key)],
                            "label": run_label(key, fig_scenarios[(fig, key)],
                                               designs[(fig, key)]),
                            "metrics": fig_runs[(fig, key)]["metrics"],
                        }
                        for key in keys
                    },
                }
                for fig, (tau, keys) in FIGURES.items()
            },
            "experiment": {f"tau{tau:g}": exp_runs[tau]["metrics"] for tau in TABLE_DELAYS},
            "tables": {
                f"{source}_p{p}_tau{tau:g}": m for (source, p, tau), m in table_metrics.items()
            },
            "paper_tables": {f"p{p}_tau{tau:g}": v for (p, tau), v in PAPER_TABLES.items()},
        }
        (out / "results.json").write_text(
            json.dumps(json_safe(summary), indent=1, allow_nan=False)
        )
        written.append(out / "results.json")

        # 7. The report and the index.
        elapsed = time.perf_counter() - started
        fig_horizon = sorted({s["run"]["duration"] for s in fig_scenarios.values()})
        quick_note = (
            f" **Quick mode**: the experiment and table runs are shortened to "
            f"{QUICK_DURATION:g} s, their numbers are not comparable to the paper's."
            if args.quick else ""
        )
        report = [
            "# Reproduction of the paper's results in simulation",
            "",
            f"Generated by `omniadrc reproduce{' --quick' if args.quick else ''}` in "
            f"{elapsed:.1f} s.{quick_note}",
            "",
            "Horizons: the figure runs simulate "
            + ", ".join(f"{h:g}" for h in fig_horizon)
            + " s (`paper-simulation`); the experiment and table runs "
            + ", ".join(f"{h:g}" for h in planned)
            + " s (`paper-experiment`: two periods of the curve). The paper does not state the "
            "horizon of its runs, so its IAE values compare only roughly; RMSE does not depend "
            "on the horizon once the transient is over. Steady metrics are over the second "
            "half of each run.",
            "",
            "## Figures 3 and 4: the proposed scheme against sequential sub-predictors",
            "",
            "B2 is the paper's comparison [4] as reconstructed in docs/method.md §8. The paper "
            "compares one design at two delays, so B2 keeps its τ = 0.5 s design "
            f"(m = {FIXED_SUB_PREDICTORS['stages']} stage, stage gain "
            f"K_i = {FIXED_SUB_PREDICTORS['stage_gain']:g} 1/s) in both figures; Figure 4 also "
            "shows B2 re-tuned for τ = 1 s by the simulator's automatic design (stages of at "
            "most 0.1 s), what a user of B2 would do.",
            "",
            *[t + "\n" for t in figure_texts],
            comparison_md,
            "",
            f"## Experiment figures (p = {EXPERIMENT_ORDER}, realistic simulation)",
            "",
            "`paper-experiment-disturbed`: VICON-level noise, 1 % lost samples, ±5 ms link "
            "jitter, motor limits and a persistent drift with a slow sinusoid and a random "
            "walk.",
            "",
            *exp_texts,
            "",
            "## Tables 1-3: RMSE and IAE against the paper's experiment",
            "",
            "Per delay the paper's numbers (real robot) first, then the ideal simulation "
            "(`paper-experiment`: no disturbance, no noise) and the realistic one. Simulated "
            "horizon: " + ", ".join(f"{h:g}" for h in horizons) + " s.",
            "",
            tables_paragraph(table_metrics),
            "",
            *tables_md,
        ]
        (out / "report.md").write_text("\n".join(report) + "\n")
        written.append(out / "report.md")
        index = [
            "# Reproduction of the paper's results (simulation)",
            "",
            "Start with [`report.md`](report.md): the figures explained from this run's "
            "numbers, and Tables 1-3 next to the paper's." + quick_note,
            "",
            "Files:",
            "",
            *[f"- `{p.name}`" for p in written],
            "",
        ]
        (out / "README.md").write_text("\n".join(index))
        written.append(out / "README.md")
        progress.step(1, "report.md, README.md")
    finally:
        progress.close()
    print(f"wrote {len(written)} files to {out}/ in {time.perf_counter() - started:.1f} s")
    for p in written:
        print(f"  {p}")
    return 0
