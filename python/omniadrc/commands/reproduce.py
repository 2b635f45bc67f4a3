"""Regenerate the paper's evidence from simulation: Figures 3-4, experiment figures, Tables 1-3.

* Figures 3 and 4: plane trajectories on ``paper-simulation`` at τ = 0.5 s and 1 s, the proposed
  scheme against the sequential sub-predictors (the paper's comparison [4]), with the
  metrics of both in ``comparison.md``/``.csv``.
* Experiment figures (trajectory, body velocities, position and orientation errors) for
  τ = 0.1, 0.2, 0.3 s with p = 5 on ``paper-experiment-disturbed`` (the experiment with VICON
  noise, link jitter, motor limits and a persistent disturbance: the realistic counterpart of
  the paper's robot runs).
* Tables 1-3 (p = 3, 4, 5; τ = 0.1, 0.2, 0.3 s): RMSE and IAE per axis from the ideal
  (``paper-experiment``) and the realistic (``paper-experiment-disturbed``) simulation, next to
  the paper's experimental numbers, as Markdown and CSV.

All runs go through the simulator's parallel batch API. ``--quick`` shortens the runs (for CI);
the numbers then are not comparable with the paper's.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omniadrc import _native
from omniadrc.commands.simulate import json_safe
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

NAME = "reproduce"
HELP = "regenerate the paper's figures and tables from simulation"

#: The paper's experimental Tables 1-3 (real robot; method.md §7): (p, τ) → RMSE x, y, ψ and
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
FIGURE_DELAYS = {3: 0.5, 4: 1.0}
FIGURE_CONTROLLERS = ("proposed", "sub-predictors")
EXPERIMENT_ORDER = 5
QUICK_DURATION = 8.0
METRIC_COLUMNS = ("rmse_x", "rmse_y", "rmse_psi", "iae_x", "iae_y", "iae_psi")
SOURCES = {
    "ideal": ("paper-experiment", "simulation, ideal (paper-experiment)"),
    "realistic": (
        "paper-experiment-disturbed",
        "simulation, realistic (paper-experiment-disturbed)",
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc reproduce``."""
    parser.add_argument(
        "--out", default="out/reproduce", metavar="DIR",
        help="output directory (default: out/reproduce)",
    )
    parser.add_argument(
        "--quick", action="store_true",
        help=f"shortened runs ({QUICK_DURATION:g} s) for CI; numbers not comparable to the paper",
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
        return f"{v:.4g}"
    return str(v)


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([["" if v is None else v for v in row] for row in rows])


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


def run(args: argparse.Namespace) -> int:
    """Run every simulation of the reproduction and write the figures and tables."""
    from omniadrc import plots

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = QUICK_DURATION if args.quick else None
    started = time.perf_counter()

    # 1. Scenarios.
    sim_base = load_scenario("paper-simulation")
    fig_scenarios = {
        (fig, c): validate_scenario(
            apply_overrides(sim_base, controller=c, tau=tau, duration=duration)
        )
        for fig, tau in FIGURE_DELAYS.items()
        for c in FIGURE_CONTROLLERS
    }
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

    n_files = len(FIGURE_DELAYS) + len(TABLE_DELAYS) + 3 + 1
    progress = _Progress(
        len(fig_scenarios) + len(exp_scenarios) + len(table_scenarios) + n_files,
        enabled=not args.no_progress,
    )
    written: list[Path] = []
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
        for fig, tau in FIGURE_DELAYS.items():
            runs = {c: fig_runs[(fig, c)] for c in FIGURE_CONTROLLERS}
            path = out / f"figure{fig}_paper_simulation_tau{tau:.1f}.png"
            plots.plot_plane_comparison(
                runs, path,
                title=f"Figure {fig} (simulation): paper-simulation curve, τ = {tau:g} s, "
                f"p = {sim_base['observer']['order']}",
            )
            written.append(path)
            progress.step(1, path.name)
            for c in FIGURE_CONTROLLERS:
                m = _flat_metrics(runs[c]["metrics"])
                comparison_rows.append(
                    [fig, tau, c] + [m[k] for k in (
                        "rmse_x", "rmse_y", "rmse_psi", "rmse_steady_x", "rmse_steady_y",
                        "rmse_steady_psi", "peak_x", "peak_y", "diverged", "divergence_time",
                        "horizon_s",
                    )]
                )
        comp_header = [
            "figure", "tau_s", "controller", "rmse_x", "rmse_y", "rmse_psi", "rmse_steady_x",
            "rmse_steady_y", "rmse_steady_psi", "peak_x", "peak_y", "diverged",
            "divergence_time_s", "horizon_s",
        ]
        _write_csv(out / "comparison.csv", comp_header, comparison_rows)
        (out / "comparison.md").write_text(
            "# Figures 3-4: proposed scheme against sequential sub-predictors\n\n"
            "Scenario `paper-simulation` (no disturbance), metres and radians; steady = second "
            "half of the run.\n\n" + _markdown_table(comp_header, comparison_rows) + "\n"
        )
        written += [out / "comparison.csv", out / "comparison.md"]

        # 4. Experiment figures.
        for tau in TABLE_DELAYS:
            path = out / f"experiment_tau{tau:.1f}_p{EXPERIMENT_ORDER}.png"
            plots.plot_experiment(
                exp_runs[tau], path,
                title=f"Experiment (realistic simulation): τ = {tau:g} s, p = {EXPERIMENT_ORDER}",
            )
            written.append(path)
            progress.step(1, path.name)

        # 5. Tables 1-3.
        header = ["tau_s", "source", *METRIC_COLUMNS, "horizon_s", "diverged"]
        all_tables = []
        for i, p in enumerate(TABLE_ORDERS, start=1):
            rows = []
            for tau in TABLE_DELAYS:
                for source, (_, label) in SOURCES.items():
                    m = _flat_metrics(table_metrics[(source, p, tau)])
                    rows.append(
                        [tau, label, *[m[k] for k in METRIC_COLUMNS], m["horizon_s"],
                         m["diverged"]]
                    )
                rows.append([tau, "paper (real robot)", *PAPER_TABLES[(p, tau)], None, False])
            stem = f"table{i}_p{p}"
            _write_csv(out / f"{stem}.csv", header, rows)
            text = (
                f"# Table {i}: error indices with an observer of p = {p} states\n\n"
                "RMSE in m (x, y) and rad (ψ); IAE in m·s and rad·s over the horizon shown "
                "(the paper does not state its horizon, so IAE compares only roughly).\n\n"
                + _markdown_table(header, rows) + "\n"
            )
            (out / f"{stem}.md").write_text(text)
            all_tables.append(text)
            written += [out / f"{stem}.csv", out / f"{stem}.md"]
            progress.step(1, stem)

        # 6. Everything as JSON, and an index.
        summary = {
            "quick": bool(args.quick),
            "figures": {
                f"figure{fig}": {
                    c: fig_runs[(fig, c)]["metrics"] for c in FIGURE_CONTROLLERS
                }
                for fig in FIGURE_DELAYS
            },
            "experiment": {f"tau{tau:g}": exp_runs[tau]["metrics"] for tau in TABLE_DELAYS},
            "tables": {
                f"{source}_p{p}_tau{tau:g}": m for (source, p, tau), m in table_metrics.items()
            },
            "paper_tables": {f"p{p}_tau{tau:g}": v for (p, tau), v in PAPER_TABLES.items()},
        }
        (out / "results.json").write_text(json.dumps(json_safe(summary), indent=1))
        written.append(out / "results.json")
        elapsed = time.perf_counter() - started
        index = [
            "# Reproduction of the paper's results (simulation)",
            "",
            f"Generated by `omniadrc reproduce{' --quick' if args.quick else ''}` in "
            f"{elapsed:.1f} s." + (
                " Quick mode: shortened runs, numbers not comparable to the paper."
                if args.quick else ""
            ),
            "",
            "Files:",
            "",
            *[f"- `{p.name}`" for p in written],
            "",
            *all_tables,
        ]
        (out / "README.md").write_text("\n".join(index) + "\n")
        written.append(out / "README.md")
        progress.step(1, "README.md")
    finally:
        progress.close()
    print(f"wrote {len(written)} files to {out}/ in {time.perf_counter() - started:.1f} s")
    for p in written:
        print(f"  {p}")
    return 0
