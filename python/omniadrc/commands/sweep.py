"""Sweep a grid over τ, p, K, controller and disturbance, and search the largest tracked delay.

Every grid point is one simulation (run in parallel on all cores, without a Python call per
step); the results go to ``sweep.csv`` and ``sweep.png`` (a metric against τ, one line per
combination of the other parameters). Then, for each controller (and disturbance) of the
grid, the simulator bisects the largest delay it tracks with bounded error (steady position
RMSE ≤ ``--criterion`` m, no divergence), written as ``largest_tracked_delay.md``/``.csv``
and printed as a table.

With ``--mismatch LIST`` every point is also run with the plant's delay ``τ (1 + m)`` for
each m of the list while the controller assumes τ; the figure then shows the metric against
``τ_plant / τ_controller`` (one line per τ and the other parameters), and the CSV has the
columns ``mismatch`` and ``plant_ratio``. ``--delay fixed,estimating`` runs every point both
with the fixed delay and with the online estimation started from τ (the column ``delay``):
with ``--mismatch`` that is the figure of the fixed-delay controller against the estimating
one. Without ``--delay`` the proposed controller learns the delay when the scenario file says
so (``[controller.delay_estimation]``, as the designs of ``omniadrc tune`` do), the baselines
keep τ. The guess and bounds of such a file's estimate belong to its own delay τ₀
(``controller.delay``; a design of ``omniadrc tune`` learns within
``[τ₀(1 − m)/1.25, τ₀(1 + m)·1.25]``), so at a grid point τ, and at each delay the search
tries, they are scaled by τ/τ₀ (``scenario_with_delay``; the upper one at most what the
simulator's delay line lets an estimate reach); at τ = 0 there is nothing to learn and the
point runs with the delay fixed (column ``delay`` = ``fixed``), as ``omniadrc tune`` does,
unless ``--tau-guess`` asks to learn it from a guess (the file's bounds then stay). The
CSV's ``tau`` is the grid's delay (the plant's, before a ``--mismatch``); with
``--tau-guess`` the controller starts from the guess, in a column ``tau_guess`` of its own.

With ``--scheduler ADDRESS`` the grid runs on that Dask cluster (one task per point, the seed
inside the scenario), otherwise on this machine's cores through the simulator's own thread
pool. The results are the same either way.

Lists are comma-separated (``0.1,0.2,0.5``) or ranges ``start:stop:step`` (stop included).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
from pathlib import Path
from typing import Any

from omniadrc import _native
from omniadrc.commands.reproduce import _flat_metrics, _markdown_table
from omniadrc.commands.simulate import (
    CONTROLLERS,
    DISTURBANCES,
    add_scenario_arguments,
    scenario_field_overrides,
)
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

NAME = "sweep"
HELP = "grid sweep over tau, p, K, controller, disturbance; largest tracked delay per controller"


def float_list(text: str) -> list[float]:
    """``a,b,c`` or ``start:stop:step`` (inclusive) as floats."""
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
                raise ValueError
            n = int(math.floor((parts[1] - parts[0]) / parts[2] + 1e-9)) + 1
            return [round(parts[0] + i * parts[2], 12) for i in range(n)]
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a,b,c or start:stop:step with step > 0, got {text!r}"
        ) from None


def int_list(text: str) -> list[int]:
    """``3,4,5`` or ``1:6:1`` as ints."""
    values = float_list(text)
    if any(v != int(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected integers, got {text!r}")
    return [int(v) for v in values]


def choice_list(choices: tuple[str, ...]):
    """A comma-separated subset of ``choices`` (``all`` for every one)."""

    def parse(text: str) -> list[str]:
        if text == "all":
            return list(choices)
        items = [x.strip() for x in text.split(",") if x.strip()]
        bad = [x for x in items if x not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {', '.join(choices)} (or all), got {text!r}"
            )
        return items

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc sweep``."""
    add_scenario_arguments(parser, default="paper-experiment-disturbed")
    parser.add_argument(
        "--controllers", type=choice_list(CONTROLLERS), default=list(CONTROLLERS),
        metavar="LIST", help="controllers (default: all four)",
    )
    parser.add_argument(
        "--tau", type=float_list, default=float_list("0:1.0:0.1"), metavar="LIST",
        help="delays, s (default 0:1.0:0.1)",
    )
    parser.add_argument(
        "--order", type=int_list, default=None, metavar="LIST",
        help="observer extended states p (default: the scenario's)",
    )
    parser.add_argument(
        "--k", type=float_list, default=None, metavar="LIST",
        help="tracking gains K, 1/s (default: the scenario's)",
    )
    parser.add_argument(
        "--disturbance", type=choice_list(DISTURBANCES), default=None, metavar="LIST",
        help="disturbance presets (default: the scenario's own disturbance)",
    )
    parser.add_argument(
        "--metric", default="rmse_steady_x", help="metric plotted (default rmse_steady_x)"
    )
    parser.add_argument(
        "--criterion", type=float, default=0.05, metavar="M",
        help="tracking: steady position RMSE at most M metres (default 0.05)",
    )
    parser.add_argument(
        "--max-delay", type=float, default=2.0, metavar="S",
        help="upper end of the delay search, s (default 2.0)",
    )
    parser.add_argument(
        "--tolerance", type=float, default=0.01, metavar="S",
        help="resolution of the delay search, s (default 0.01)",
    )
    parser.add_argument(
        "--delay", type=choice_list(("fixed", "estimating")), default=None, metavar="LIST",
        help="fixed (the controller keeps tau) and/or estimating (it starts from tau and "
        "learns the plant's delay online); default: estimating with --estimate-delay, else as "
        "the scenario says (its [controller.delay_estimation], for the proposed controller)",
    )
    parser.add_argument(
        "--mismatch", type=float_list, default=None, metavar="LIST",
        help="relative delay mismatches m: the plant's delay is tau (1 + m), the controller "
        "assumes tau (e.g. -0.3,-0.1,0,0.1,0.3); plots the metric against tau_plant/tau",
    )
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="run the grid on the Dask cluster at ADDRESS (tcp://host:8786)",
    )
    parser.add_argument("--no-search", action="store_true", help="skip the delay search")
    parser.add_argument(
        "--out", default="out/sweep", metavar="DIR", help="output directory (default out/sweep)"
    )


def _grid(args: argparse.Namespace, base: dict[str, Any]) -> list[tuple[dict[str, Any], dict]]:
    orders = args.order or [None]
    gains = args.k or [None]
    disturbances = args.disturbance or [None]
    mismatches = getattr(args, "mismatch", None) or [None]
    # Without --delay: estimating with --estimate-delay; otherwise as the scenario file says
    # (a file that learns the delay, such as a design of `omniadrc tune`, keeps learning it
    # with the proposed controller; the baselines cannot estimate and keep τ).
    file_estimates = isinstance(base.get("controller", {}).get("delay_estimation"), dict)
    delays = getattr(args, "delay", None) or [None]
    guess = getattr(args, "tau_guess", None)
    points = []
    seen: set[str] = set()
    for c, tau, p, k, dist, mis, delay in itertools.product(
        args.controllers, args.tau, orders, gains, disturbances, mismatches, delays
    ):
        if delay is None:
            delay = "estimating" if getattr(args, "estimate_delay", None) or (
                file_estimates and c == "proposed"
            ) else "fixed"
        if delay == "estimating" and tau == 0 and guess is None:
            # Nothing to learn at τ = 0 (the commands act at once), unless a guess elsewhere
            # was asked for (--tau-guess).
            delay = "fixed"
        estimating = delay == "estimating"
        start = base
        if not estimating and "delay_estimation" in base.get("controller", {}):
            # "fixed": the file's estimation is switched off.
            start = {**base, "controller": {
                k: v for k, v in base["controller"].items() if k != "delay_estimation"
            }}
        elif estimating and file_estimates and tau > 0:
            # The file's guess and bounds moved to this τ (scaled by τ/τ₀).
            start = _native.scenario_with_delay(base, tau)
        scenario = validate_scenario(
            apply_overrides(
                start, controller=c, tau=tau, order=p, k=k, disturbance=dist, mismatch=mis,
                **scenario_field_overrides(args),
                estimate_delay=estimating or None,
                tau_guess=(tau if guess is None else guess) if estimating else guess,
            )
        )
        params = {
            "controller": c,
            # The grid's delay: the plant's before a mismatch, and the controller's unless it
            # starts from --tau-guess (a column of its own).
            "tau": tau,
            "order": scenario["observer"]["order"],
            "k": scenario["controller"]["tracking_gain"],
            "disturbance": dist or "scenario",
            "delay": delay,
        }
        if guess is not None:
            params["tau_guess"] = guess if estimating else ""
        if mis is not None:
            params["mismatch"] = mis
            params["plant_ratio"] = round(1.0 + mis, 12)
        key = repr((c, tau, p, k, dist, mis, delay))
        if key in seen:
            # --delay fixed,estimating at τ = 0: both are the fixed run.
            continue
        seen.add(key)
        points.append((params, scenario))
    return points


def run(args: argparse.Namespace) -> int:
    """Run the grid and the delay search; write CSV, PNG and the table."""
    from omniadrc import plots

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_scenario(args.scenario)
    points = _grid(args, base)
    estimation = base.get("controller", {}).get("delay_estimation")
    if isinstance(estimation, dict) and any(par["delay"] == "estimating" for par, _ in points):
        tau0 = float(base["controller"].get("delay", 0.0))
        window = ", ".join(
            f"{b} {estimation[b]:g} s" for b in ("min", "max") if b in estimation
        )
        print(
            f"sweep: {args.scenario} learns the delay ({window or 'default bounds'}) around "
            f"its tau = {tau0:g} s; at each tau of the grid and of the search they scale by "
            f"tau/{tau0:g}",
            flush=True,
        )
    print(f"sweep: {len(points)} runs on {args.scenario} …", flush=True)
    scenarios = [s for _, s in points]
    if args.scheduler:
        from omniadrc.cluster import open_client, run_batches

        with open_client(args.scheduler) as client:
            metrics = [m for b in run_batches(client, [[s] for s in scenarios]) for m in b]
    else:
        metrics = _native.simulate_batch(scenarios, True)
    rows = [{**params, **_flat_metrics(m)} for (params, _), m in zip(points, metrics, strict=True)]
    if args.metric not in rows[0]:
        raise ValueError(
            f"unknown metric {args.metric!r}; expected one of "
            + ", ".join(k for k in rows[0] if k.startswith(("rmse", "iae", "peak")))
        )
    header = list(rows[0])
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=header)
        w.writeheader()
        w.writerows(rows)
    candidates = ("controller", "order", "k", "disturbance", "delay")
    if args.mismatch:
        candidates = ("controller", "tau", "order", "k", "disturbance", "delay")
    varying = [g for g in candidates if len({str(r[g]) for r in rows}) > 1] or ["controller"]
    if args.mismatch:
        plots.plot_sweep(
            rows, out / "sweep.png", x="plant_ratio", metric=args.metric, group=varying,
            title=f"{args.metric} against τ_plant / τ_controller on {args.scenario} "
            "(× = diverged)",
        )
    else:
        plots.plot_sweep(
            rows, out / "sweep.png", x="tau", metric=args.metric, group=varying,
            title=f"{args.metric} against τ on {args.scenario} (× = diverged)",
        )
    print(f"wrote {out / 'sweep.csv'} and {out / 'sweep.png'}")
    if args.no_search:
        return 0

    search = {"kind": "bisection", "low": 0.0, "high": args.max_delay,
              "tolerance": args.tolerance}
    criterion = {"max_steady_position_rmse": args.criterion}
    table = []
    # One search per disturbance, observer order p and controller: the order matters (the
    # Taylor prediction's noise gain grows with p and τ), so every --order is searched.
    for dist in args.disturbance or [None]:
        for order in args.order or [None]:
            scenario = validate_scenario(
                apply_overrides(
                    base, disturbance=dist, order=order, k=(args.k or [None])[0],
                    **scenario_field_overrides(args),
                )
            )
            p = scenario["observer"]["order"]
            for c in args.controllers:
                r = _native.largest_tracked_delay(scenario, c, search, criterion)
                table.append([
                    c, p, dist or "scenario", r["largest_tracked_delay"],
                    r["first_failed_delay"], len(r["trials"]),
                ])
    header = ["controller", "p", "disturbance", "largest_tracked_delay_s",
              "first_failed_delay_s", "runs"]
    with open(out / "largest_tracked_delay.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([["" if v is None else v for v in row] for row in table])
    md = _markdown_table(header, table)
    (out / "largest_tracked_delay.md").write_text(
        f"# Largest tracked delay on {args.scenario}\n\n"
        f"Tracked: no divergence and steady (second-half) position RMSE ≤ {args.criterion:g} m; "
        f"bisection over [0, {args.max_delay:g}] s to {args.tolerance:g} s.\n\n" + md + "\n"
    )
    print()
    print(md)
    print(f"\nwrote {out / 'largest_tracked_delay.md'} and {out / 'largest_tracked_delay.csv'}")
    return 0
